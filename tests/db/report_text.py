"""What the PDF report's pages say and draw, read from the figures it is written from."""

import matplotlib.pyplot as plt
from matplotlib.text import Text

from db.export.report import report_pages


def page_text(fig) -> str:
    """Every piece of text on a page (titles, labels, ticks, table cells), one per line, as drawn."""
    fig.canvas.draw()  # tick labels and date offsets are made when the page is drawn
    texts = [t.get_text() for t in fig.findobj(Text)]
    texts += [
        cell.get_text().get_text() for ax in fig.axes for table in ax.tables for cell in table.get_celld().values()
    ]
    return "\n".join(t for t in texts if t)


def read_pages(data) -> list:
    """The report's pages as (text, figure) pairs; the figures are closed, their artists still readable."""
    pages = []
    for fig in report_pages(data):
        pages.append((page_text(fig), fig))
        plt.close(fig)
    return pages


def table_rows(fig) -> dict[str, list[str]]:
    """The summary table: its first column's label → the other cells, in order."""
    (table,) = [table for ax in fig.axes for table in ax.tables]
    cells = table.get_celld()
    rows = sorted({r for r, _ in cells})
    columns = sorted({c for _, c in cells})
    return {
        cells[r, 0].get_text().get_text(): [cells[r, c].get_text().get_text() for c in columns[1:]] for r in rows[1:]
    }
