"""prinet.preprocess."""
