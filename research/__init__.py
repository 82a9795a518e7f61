"""The research on top of the robot stack: everything that trains, searches, evaluates or studies.

Nothing in services/ or sim/ imports this package (the import contract in .importlinter); it may import
every layer below it. Subpackages: ``harness`` (the stack's cores in one process, the gym env), ``dqn``
(trainers, curriculum, sweep), ``detector`` (data set, CNN training, calibration, evaluation, MOT),
``studies`` (the paper's table and studies, the PID search, the SB3 baseline, statistics) and ``jobs``
(local or Ray job pools).
"""
