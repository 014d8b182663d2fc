"""Parameter studies: sweeps, Morris sensitivity and Optuna calibration of any registered study
kind (studies/kinds.py), each case a run folder, run on Dask distributed (params/executor.py)."""
