"""mmteleop: shared teleoperation of robot arms under large time-varying delays.

The package holds what every part shares: the exception root, the message models
and the command-line entry point. The method's parts live in the sibling packages
``robot_model``, ``server``, ``console`` and ``scenarios``.
"""

__version__ = "0.1.0"
