"""pwmp: implicit piece-wise sparse polynomial residual generators for manipulators.

Layers, each importing only those below it (``tests/test_layers.py`` reads the imports):

- ``pwmp.models.core``: features, library, polynomial set, model file, metrics, η,
  alarm states, detector, localisation, ``detect_recording`` (numpy and msgpack only);
- ``pwmp.models.sim``: the simulators and fault injection;
- ``pwmp.models.fit``: Algorithm 1 and the merged modes, solvers, autotune, evaluation;
- ``pwmp.agent``: the Eclipse Zenoh edge agent, replay and record (on the core only);
- ``pwmp.cli``: every verb and its validators (top).
"""

__version__ = "0.1.0"
