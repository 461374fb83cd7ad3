"""mmteleop: shared teleoperation of robot arms under large time-varying delays.

The package holds what every part shares: the exception root, the message models
and the command-line entry point. The method's parts live in the
subpackages ``mmteleop.robot_model``, ``mmteleop.server``, ``mmteleop.console`` and
``mmteleop.scenarios`` (the repository's folders ``robot_model/``, ``server/``,
``console/`` and ``scenarios/``; docs/architecture.md, "Layers").
"""

__version__ = "0.1.0"
