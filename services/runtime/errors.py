"""Exceptions shared by the cores and the bus shell."""


class InputError(ValueError):
    """A message that is well-formed on the wire but unusable (wrong image size, inverted box, ...).

    A core raises it; the bus shell counts the message as dropped, logs it (rate-limited) and goes on.
    """
