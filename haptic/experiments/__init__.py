"""Headless experiments that reproduce the paper (pulses, Table 1, contact)."""
