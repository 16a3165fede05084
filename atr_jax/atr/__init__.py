"""The ATR method: a run's settings, the demotion step, the loop's state and stopping rule, the checkpoint."""
