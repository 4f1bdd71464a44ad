"""The one exception type the engine raises for problems a user can fix."""


class MFMError(Exception):
    """A problem with the workspace, the params, the stage graph or a run.

    The message names the file, key or stage concerned and what was expected; the CLI prints it
    without a traceback and exits with status 2.
    """
