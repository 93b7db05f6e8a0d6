"""prinet.train."""
