"""Suite-wide setup (none needed: the laboratory series is package data)."""
