"""Root of the pipeline's error hierarchy; each subsystem defines its own subclasses."""


class PipelineError(Exception):
    """An input or option the pipeline cannot work with; its message is a one-line explanation."""
