"""What a tuner needs to know of a study other tuners share (kept apart from `models.tuning`, so
that the storages in `pipelines.learning.studies` can name it without importing torch)."""


class NoTrialLeft(RuntimeError):
    """What a storage shared by several tuners raises from `ask` when the study already holds its
    trials (`pipelines.learning.studies.StudyFull`): the tuner runs the trials it got and stops."""
