"""Running a session on any rig: the rig interface, clocks, real-time priority, the supervisor, the executor, the session builder."""
