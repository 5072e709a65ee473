"""The closed loop in simulation: the compiled ticks and runs, :func:`~sulpes.sim.loop.simulate`,
its setup, per-sample advance and result, and batches."""
