"""Driving runs: one ATR run, replicates in one program, sweeps, the pre-flight check, a run folder read back."""
