"""What a person reads: figures (matplotlib) and the self-contained HTML report.

The top floor below the CLI: it reads results and never feeds back into the core.
"""
