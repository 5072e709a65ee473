"""What is run on top of the loop: scenarios and their configs, the paper's reproduction and
report, metrics, comparisons, the soak and the fault campaign."""
