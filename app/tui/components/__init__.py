"""Screens and widgets of the two apps, each .tcss beside the module that uses it."""
