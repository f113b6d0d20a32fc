"""Learned policies: networks, CRR and BC, the training loop (BCQ, TD3, tuning and the registry: issue 5)."""
