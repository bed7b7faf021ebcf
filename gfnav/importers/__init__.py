"""Importers of real array logs: packet formats and boards, chosen by name on the command line (``gfnav import``).

A format is a module with ``DESCRIPTION`` and ``decode(data: bytes, imus: int) -> stream.Packets``
(e.g. :mod:`gfnav.importers.openshoe`); a board is an entry of :data:`gfnav.importers.boards.BOARDS`; and
:func:`gfnav.importers.stream.assemble` turns the packets of any format into a log for any board.
"""

from __future__ import annotations

from gfnav.importers import openshoe
from gfnav.importers.boards import BOARDS

__all__ = ["BOARDS", "FORMATS"]

#: Packet formats by command-line name.
FORMATS = {"openshoe": openshoe}
