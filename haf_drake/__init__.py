"""haf-drake: Drake simulation, whole-body control and HAF-VLA policies for a humanoid."""

__version__ = "0.1.0"
