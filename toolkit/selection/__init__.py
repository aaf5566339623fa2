"""The selection stage: targets, unit-selection costs, the lattice a selector searches, the
:class:`Selector` contract of selector plugins and the :class:`Path` it returns.

    Targets (one phone per frame) -> Lattice (candidates, target and concatenation costs)
        -> run_selector(selector, lattice) -> Path (selected samples, cost breakdown, time)

Modules: ``targets``, ``costs`` (the definitions), ``build`` (the lattice's construction),
``candidates`` (which samples are a target's candidates, and their target costs),
``lattice`` (the query API a selector reads), ``minplus`` (the pruned min-plus step),
``neighbours`` (the same-sequence fix-up), ``selector`` (the contract, ``run_selector``,
``synthesise``), ``streaming`` (targets as they arrive: ``StreamLattice``,
``open_stream``). Plugin authors subclass ``toolkit.selection.Selector`` and read only the
lattice's public methods (plugins/README.md has the table).
"""

from toolkit.selection.build import build_lattice, lattice_from_database
from toolkit.selection.costs import CostParams
from toolkit.selection.lattice import Lattice
from toolkit.selection.selector import (
           DecidedFrame,
           Path,
           Selector,
           StreamingSelector,
           make_selector,
           path_cost,
           run_selector,
           synthesise,
)
from toolkit.selection.targets import (
           Targets,
           targets_from_alignment,
           targets_from_phones,
)

__all__ = ["CostParams", "DecidedFrame", "Lattice", "Path", "Selector", "StreamingSelector",
           "Targets", "build_lattice", "lattice_from_database", "make_selector", "path_cost",
           "run_selector", "synthesise", "targets_from_alignment", "targets_from_phones"]
