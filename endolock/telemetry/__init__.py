"""Timing spans, metrics and recording."""
