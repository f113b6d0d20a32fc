"""The drop and MDP stage: a CitySim drop (the format is the contract `pipelines.citysim`) read and
validated into the lake (`ingest`), its signal log repaired (`spat`), its vehicles turned into MDP
transitions (`mdp`), all drops' transitions into the dataset (`dataset`); synthetic drops (`synth`)
and the stage's benchmarks."""
