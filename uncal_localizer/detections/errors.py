"""Refusals of the detection adapters: a message that breaks the input contract."""


class MalformedMessageError(ValueError):
    """A detections message is structurally wrong; the text says exactly what is wrong."""
