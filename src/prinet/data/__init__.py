"""prinet.data."""
