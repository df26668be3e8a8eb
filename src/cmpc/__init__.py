"""cmpc: Contingency Model Predictive Control for automated vehicles."""

__version__ = "0.1.0"
