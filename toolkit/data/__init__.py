"""The data stage: mouth databases (HDF5), phone alignments and the phone inventory.

Everything downstream (features, selection, evaluation) reads a :class:`Database`; nothing
here imports from the later stages.
"""

from toolkit.data.alignment import Alignment, read_alignment
from toolkit.data.database import Database, load_database
from toolkit.data.phones import DEFAULT_INVENTORY

__all__ = ["Alignment", "Database", "DEFAULT_INVENTORY", "load_database", "read_alignment"]
