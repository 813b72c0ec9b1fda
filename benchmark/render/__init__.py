"""Renderers: tables and figures drawn from runs recorded in MLflow (never from memory)."""
