"""Many closed-loop runs: the paper's experiments (``cmpc reproduce``) and parameter sweeps."""
