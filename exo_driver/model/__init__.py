"""The physics every layer shares: FAM volume-strain models, the syringe pump, the finger's kinematics and loads."""
