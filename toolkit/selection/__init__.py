"""The selection stage: targets, unit-selection costs, the lattice a selector searches, the
:class:`Selector` contract of selector plugins and the :class:`Path` it returns.

    Targets (one phone per frame) -> Lattice (candidates, target and concatenation costs)
        -> Selector.select -> Path (selected samples and their cost breakdown)

Plugin authors subclass ``toolkit.selection.Selector`` and read only the lattice's public
methods (plugins/README.md has the table).
"""

from toolkit.selection.costs import CostParams
from toolkit.selection.lattice import Lattice, build_lattice
from toolkit.selection.selector import (
           Path,
           Selector,
           make_selector,
           path_cost,
           synthesise,
)
from toolkit.selection.targets import (
           Targets,
           targets_from_alignment,
           targets_from_phones,
)

__all__ = ["CostParams", "Lattice", "Path", "Selector", "Targets", "build_lattice",
           "make_selector", "path_cost", "synthesise", "targets_from_alignment",
           "targets_from_phones"]
