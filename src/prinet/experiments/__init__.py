"""prinet.experiments: one module per paper experiment (reading runs and evaluations through prinet.train.records,
drawing with prinet.plots). ``volume``: the data volume per stage (Fig. 5)."""

__all__: list[str] = []
