"""The project's own mutation fuzzer of every reading command (docs/fuzzing.md).

``python -m tests.fuzz --seed S --cases N`` (or ``--minutes M``) makes good inputs from
project code (grasp files, a dataset directory, a packed file, a model bundle, a Tekscan
export, the ``.mat`` files ``haptic import lhf`` reads), mutates them at byte and structure
level, runs the reading commands that take each mutant in a real child process and checks
the invariants every command keeps on any input; ``--replay SEED-INDEX`` runs one case
again. Deterministic given the seed.
"""
