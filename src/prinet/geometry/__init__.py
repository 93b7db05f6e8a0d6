"""prinet.geometry."""
