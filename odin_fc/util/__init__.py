"""Helpers with no vehicle knowledge, shared by all three parts: crash-safe files, argparse value types."""
