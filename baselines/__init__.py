"""Baselines the paper compares with, each registered as a plugin (entry-point group ``clue_ai.methods``)."""
