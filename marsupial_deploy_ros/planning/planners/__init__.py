"""Planner families, one module each, built by the planner registry."""
