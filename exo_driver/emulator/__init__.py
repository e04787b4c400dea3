"""An emulated rig on a pseudo-terminal: the firmware's node logic in Python behind wire protocol 1."""
