"""The runtime layer every service and the simulator share: the bus (``bus``, with the sender rules of
``senders`` and the kernel ``channel_filter``), the typed channel registry (``channels``), configs
(``config``), the service loop (``service``), message building (``messages``), frame-order checks
(``freshness``), model files (``modelfile``) and the command envelope (``limits``). How a service is
built from a pure core and a thin shell: services/runtime/README.md.
"""
