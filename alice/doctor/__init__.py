"""``alice doctor``: what an operator runs on the robot's board before trusting it.

``inventory`` lists the cameras and USB-serial adapters the board has, ``probe`` runs the
configured pipeline for a while and measures it from outside, ``verdict`` turns the
measurement into a plain answer, ``cli`` prints it and sets the exit status.
"""
