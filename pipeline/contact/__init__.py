"""The contact model: rigid rough surfaces on a (visco)elastic half-space in steady sliding."""
