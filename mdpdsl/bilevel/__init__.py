"""Bi-level decomposition."""
