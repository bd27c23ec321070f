"""One exception type for bad input: the CLI prints its message as one line."""


class MisrewardError(ValueError):
    """A problem with the user's input or files; the message names it and the fix."""


def check(condition: bool, message: str) -> None:
    if not condition:
        raise MisrewardError(message)
