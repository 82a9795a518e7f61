"""The runtime layer every service and the simulator share: the bus (``bus``), the typed channel
registry (``channels``), configs (``config``), the service loop (``service``), message building
(``messages``), frame-order checks (``freshness``) and model files (``modelfile``).

How a service is built (every service follows it; the process list is services/launcher/processes.py):

- **Core** (``services/<name>/core.py``, the simulator's ``sim/core.py``): a class built from frozen
  config dataclasses (``param`` fields with units in names and a doc each). It imports no LCM: its
  inputs are bus messages (``aquatrack`` types) and so are its outputs. Time comes from the messages'
  ``utime`` [us], never from a clock, so a replayed log gives the same outputs as the live run. A frame-
  driven core has one entry point per trigger message returning that frame's output messages
  (``PidCore.step(tracks)``, ``SpiralCore.step(tracks)``, ``DqnCore.step(tracks)``,
  ``DetectorCore.step_detections``/``step_image``, ``MuxCore.decide(tracks)``); inputs that only update
  state are methods taking the message (``DqnCore.on_speed``, ``MuxCore.submit``). Input it cannot use
  raises ``errors.InputError`` with a one-line reason: the bus counts the message as dropped.
  Exceptions to the message rule are where the world comes in: the camera core takes an OpenCV frame
  and the capture time, the simulator's core advances its own simulated clock.
- **Shell** (``services/<name>/__main__.py``): ``create(argv) -> ServiceRunner`` parses the flags
  (``service_parser`` + ``parse_config``: the common flags and every config's; the simulator adds its
  world's parameter groups the same way), builds the core, wires
  channels to it on ``bus_from_args(ns)`` with ``bus.subscribe``/``bus.publish``, takes the runner's
  flags with ``runner.apply_args(ns)`` and returns the runner; ``python -m services.<name>`` runs it
  through ``run_service``. Tests and replays drive the same runner through its public seam
  (``runner.bus``, ``poll_once``, ``end_of_input``, ``close``) with ``--lcm-url memq://``.
"""
