"""The error type for bad user input: programs print its one-line message and exit 2."""

__all__ = ["UserError"]


class UserError(ValueError):
  """Bad input or configuration; the message names the problem and the fix."""
