"""Shared utilities: memory estimates and limits, input validation, optional extras."""
