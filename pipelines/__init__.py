"""The stages' logic as plain Python, importable and testable without Dagster.

The modules at this package's root are the shared contracts — the state (`features`), the reward
(`rewards`), the metrics (`metrics`), the tables' pandera models (`schemas`), the drop format
(`citysim`), the sites (`sites/`), the data's support and control zone (`support`), the methods
compared (`methods`), the profiles, the data root and the lake's tables — read by `models/` and
by every stage. The stages are its subpackages, in the order data flows: `drops` (a drop into the
MDP dataset), `simulation` (SUMO, the harness, the controllers), `evaluation` (runs, training
episodes, the promotion gate), `learning` (the training recipe), `experiments` (E1–E6, each with
its report section) and `reports`. docs/architecture.md draws the layers.
"""
