"""Formation controller (tasks, Jacobians, null-space laws, supervisor) and adaptation stages."""
