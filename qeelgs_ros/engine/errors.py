"""
The engine's exceptions.

:class:`ModelError` is the one "bad input" error: the message names the field
and the reason, and the command line (exit 2) and the node (``success: false``)
report it as it is.  :class:`NumericalLimitError` is a ``ModelError`` too, so
every caller treats both alike, but it says something else: the input is valid,
yet the answer lies outside what double precision represents or resolves
(overflow, or an error estimate above the accepted accuracy).
"""

__all__ = ['InputError', 'ModelError', 'NumericalLimitError']


class ModelError(ValueError):
    """
    Invalid user input; the message names the field and the reason.

    Attributes
    ----------
    field : str
        The offending field (``'system.A'``, ``'w'``, ...), or '' for the whole request.
    reason : str
        What is wrong, in words a user can act on.

    """

    def __init__(self, field, reason):
        self.field = field
        self.reason = reason
        super().__init__(f'{field}: {reason}' if field else reason)


#: The same class under the name that says what it means.
InputError = ModelError


class NumericalLimitError(ModelError):
    """
    A valid input whose answer double precision cannot give to the accepted accuracy.

    Attributes
    ----------
    rel_error_estimate : float or None
        The estimated relative error of the refused figure, when one exists
        (None for overflow and underflow).

    """

    def __init__(self, field, reason, rel_error_estimate=None):
        super().__init__(field, reason)
        self.rel_error_estimate = rel_error_estimate
