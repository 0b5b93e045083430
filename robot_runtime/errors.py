"""Errors that are the user's to fix. The CLI prints them as one line and exits with code 2, without a traceback."""


class UserError(Exception):
    """Base of every error worded for the user: a bad file, a missing device, a wrong config key."""
