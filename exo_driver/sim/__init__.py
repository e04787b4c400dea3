"""The simulated finger rig, its injectable faults and the safety fault campaign."""
