"""prinet.experiments."""
