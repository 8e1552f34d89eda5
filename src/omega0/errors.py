"""Errors shared by layers that do not import each other (here: models and training)."""


class CheckpointError(RuntimeError):
    """A checkpoint (a policy directory or a trainer checkpoint) is missing a part or does not match the model."""
