"""The therapist app's line of keys: Textual's Footer, rebuilt only when the keys it shows change.

Textual's Footer rebuilds every key on each change of focus, whether or not the keys change: on
the clinic's workspace that was a third of a tab switch. This one compares what it would show
(every shown binding's key, action, words, group, enabled state and tooltip) and keeps its keys
when that is the same.
"""

from __future__ import annotations

from textual.screen import Screen
from textual.widgets import Footer


def shown_bindings(screen: Screen) -> tuple:
    """Everything of the screen's bindings that Footer.compose draws."""
    return tuple(
        (binding.key, binding.action, binding.description, binding.group, enabled, tooltip)
        for _, binding, enabled, tooltip in screen.active_bindings.values()
        if binding.show or binding.key == screen.app.COMMAND_PALETTE_BINDING
    )


class SteadyFooter(Footer):
    _drawn: tuple | None = None

    def bindings_changed(self, screen: Screen) -> None:
        if self.is_attached and screen is self.screen and screen.app.app_focus:
            shown = shown_bindings(screen)
            if shown == self._drawn:
                return
            self._drawn = shown
        super().bindings_changed(screen)
