"""Importers of real array logs: packet formats and boards, chosen by name on the command line (``gfnav import``).

A format is a module with ``DESCRIPTION`` and ``decode(data: bytes, imus: int) -> stream.Packets``
(e.g. :mod:`gfnav.importers.openshoe`); a board is an entry of :data:`gfnav.importers.boards.BOARDS`; and
:func:`gfnav.importers.stream.assemble` turns the packets of any format into a log for any board.
"""

from __future__ import annotations

from gfnav.importers import openshoe
from gfnav.importers.boards import BOARDS

__all__ = ["BOARDS", "FORMATS", "read_log"]

#: Packet formats by command-line name.
FORMATS = {"openshoe": openshoe}


def read_log(path, format_name: str, board_name: str):
    """The log in file ``path`` (packet format ``format_name``, board ``board_name``) as a
    :class:`gfnav.importers.stream.ImportedLog`; InputError when the file cannot be read or holds no valid packet."""
    from gfnav import io
    from gfnav.exceptions import InputError
    from gfnav.importers.stream import assemble

    board = BOARDS[board_name]
    with io.open_input(path, "rb") as handle:
        data = handle.read()
    packets = FORMATS[format_name].decode(data, board.imus)
    if not len(packets.counter):
        raise InputError(f"no valid {format_name} packet for board {board.name} ({board.imus} IMUs) in its "
                         f"{len(data)} bytes", source=path)
    return assemble(packets, board)
