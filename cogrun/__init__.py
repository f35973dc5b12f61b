"""CogRun: cognitive runtime learning for safe robots, as TorchRL components."""

__version__ = "0.1.0.dev0"
