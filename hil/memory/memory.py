"""Deprecated module path: the memory is split by job (see :mod:`hil.memory.global_memory`).

Kept only so that ``from hil.memory.memory import ...`` (``hil/cli/mem.py``) still works; import
from :mod:`hil.memory` instead.
"""

from hil.memory.cycles import Lane
from hil.memory.files import list_memories, memory_path, remove
from hil.memory.global_memory import GlobalMemory
from hil.memory.protocols import LogRing, Mailbox, Message
from hil.memory.records import RecordView
from hil.memory.views import BlockView, PlainView, Snapshot
from hil.memory.windows import CardWindow

__all__ = ["BlockView", "CardWindow", "GlobalMemory", "Lane", "LogRing", "Mailbox", "Message", "PlainView",
           "RecordView", "Snapshot", "list_memories", "memory_path", "remove"]
