"""worldmodel stage."""
