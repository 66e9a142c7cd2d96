"""Spans, metrics and recordings of the loop."""
