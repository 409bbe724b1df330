"""Screens of the GCS (one main screen; dialogs live in gcs/dialogs)."""

from gcs.screens.main import MainScreen

__all__ = ["MainScreen"]
