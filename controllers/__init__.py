"""Whole-body control for a floating-base humanoid: numpy + pinocchio + osqp, no pydrake."""
