"""Machine-learning branch: Informer*, vanilla Informer, data-driven baselines, trainer."""
