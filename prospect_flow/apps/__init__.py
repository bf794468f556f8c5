"""Applications: the `prospect` CLI, scan orchestration, the demo, the paper's experiments, check."""
