"""skeleton stage."""
