"""Rerun views of recordings."""
