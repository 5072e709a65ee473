"""The robot and what it moves: the URDF and its SEA drives, the link dynamics (Pinocchio, and
the compiled ABA checked against it), the patient, and the plant that integrates them.

The plant and the patient keep the true state; nothing here sees a controller."""
