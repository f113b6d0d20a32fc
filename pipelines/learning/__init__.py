"""The learning stage: the one training recipe (`recipe`) — dataset split → algorithm → config →
training with its SUMO curve → registered version — used by the assets, the CLI and E3/E4."""
