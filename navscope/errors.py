"""User-facing errors: one clear line and a non-zero exit, never a traceback.

``--debug`` shows the traceback.
"""


class UserError(Exception):
    """Bad input from the user (wrong file, malformed config, unknown scenario...).

    ``exit_code`` is what the command returns; the message is printed as one line.
    """

    def __init__(self, message: str, exit_code: int = 2):
        super().__init__(message)
        self.exit_code = exit_code
