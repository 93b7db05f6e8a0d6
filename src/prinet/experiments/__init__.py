"""prinet.experiments: one module per paper experiment (reading runs and evaluations through prinet.train.records,
drawing with prinet.plots); not built yet."""

__all__: list[str] = []
