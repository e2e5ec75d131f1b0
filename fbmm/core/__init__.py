"""The engine's Python side (docs/design.md §2 and §8): what a step reads and writes, and the two engines.

* :mod:`fbmm.core.state`: the :class:`~fbmm.core.state.State` between two steps, its fields declared once
  (``STATE_FIELDS``);
* :mod:`fbmm.core.setup`: the :class:`~fbmm.core.setup.Setup` of a run (robot, elements, surfaces, actuators,
  sensors), fixed for all its states;
* :mod:`fbmm.core.reference`: the reference engine, plain Python, the readable statement of the step;
* :mod:`fbmm.core.compiled`: the wrapper of the compiled engine (the C++ sources are in ``fbmm/native/``);
* :mod:`fbmm.core.extension`: the loader of the compiled extension ``fbmm._engine`` (the only place that imports
  it);
* :mod:`fbmm.core.recorder`: the rows of a run's :class:`~fbmm.Result`.

:class:`fbmm.Simulator` (``fbmm/simulator.py``) is the public API over them. This package imports nothing on
import: its modules are imported by name.
"""
