"""Error types of arssmc. Each names what was wrong and what was expected."""


class SpecError(ValueError):
    """A robot/controller spec is invalid. The message starts with the dotted field name."""

    def __init__(self, field: str, message: str):
        self.field = field
        self.detail = message
        super().__init__(f"{field}: {message}")

    def __reduce__(self):  # picklable across process pools
        return (type(self), (self.field, self.detail))


class ProtocolError(ValueError):
    """A serial frame was rejected; the message names the frame/byte/field."""


class BoardError(RuntimeError):
    """A board (emulated, native or serial) failed or behaved unexpectedly."""


class BoardMismatch(BoardError):
    """The board answered, but runs another protocol, spec, controller or rate than the host's."""
