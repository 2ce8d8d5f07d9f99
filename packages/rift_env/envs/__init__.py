"""The environments: the simulation behind them, the PettingZoo, Gymnasium and AV-training views, and
their action spaces."""
