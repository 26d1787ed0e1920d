"""The base of facevis's VTK algorithms: a failed ``RequestData`` raises its own exception in the caller.

VTK turns an exception raised while a Python algorithm executes into an
error message on the terminal and an empty output; the caller learns
nothing.  A :class:`FacevisFilter` keeps that exception and its
:meth:`~FacevisFilter.update` (use it instead of ``Update``) raises it
again, so a bad input fails with the message that names it, in the fit
(:mod:`facevis.fit.filters`), the synthesis
(:mod:`facevis.kinematics.synthesis`) and the error field
(:mod:`facevis.evaluation.filter`) alike.

A subclass implements :meth:`~FacevisFilter.execute` (what ``RequestData``
would do) and sets its options with :meth:`~FacevisFilter.set_parameter`,
which marks the filter modified only when the value really changes, so an
update with the same options again does not execute again.

Examples
--------
>>> from vtkmodules.vtkCommonDataModel import vtkPolyData
>>> class Fails(FacevisFilter):
...     def __init__(self):
...         super().__init__(nInputPorts=0, nOutputPorts=1, outputType="vtkPolyData")
...     def execute(self, request, inInfo, outInfo):
...         raise ValueError("no data")
>>> Fails().update()
Traceback (most recent call last):
...
ValueError: no data
"""

from __future__ import annotations

import json

from vtkmodules.util.vtkAlgorithm import VTKPythonAlgorithmBase

__all__ = ["FacevisFilter", "same_value"]


def same_value(a, b) -> bool:
    """Whether two option values are equal, for deciding whether a filter must execute again.

    Objects with a ``to_json()`` method (feature marks, say) are equal when
    their JSON is; arrays and other values when ``a == b`` is true as one
    bool (an array comparison that is not one bool counts as different).

    Examples
    --------
    >>> import numpy as np
    >>> same_value(1.0, 1.0), same_value(np.zeros(2), np.zeros(2)), same_value("a", None)
    (True, False, False)
    """
    if hasattr(a, "to_json") and hasattr(b, "to_json"):
        return json.dumps(a.to_json(), sort_keys=True) == json.dumps(b.to_json(), sort_keys=True)
    try:
        return bool(a == b)
    except (ValueError, TypeError):
        return False


class FacevisFilter(VTKPythonAlgorithmBase):
    """A ``VTKPythonAlgorithmBase`` whose :meth:`update` re-raises the exception of a failed execution.

    Subclasses call ``super().__init__`` with the ports as for
    ``VTKPythonAlgorithmBase`` and implement :meth:`execute`.  After an
    ``Update`` the exception of the last execution, if any, is in
    :attr:`error`.
    """

    #: The exception the last execution raised, or None.
    error: BaseException | None = None

    def execute(self, request, inInfo, outInfo):
        """Fill the output from the inputs (what ``RequestData`` does); raise on bad input.

        Parameters are those of ``RequestData``: the request, the input
        information vectors (one per port) and the output information vector.
        """
        raise NotImplementedError(f"{type(self).__name__} does not implement execute()")

    def set_parameter(self, name: str, value) -> None:
        """Set the attribute ``name`` to ``value`` and mark the filter modified, unless it holds that value already."""
        old = getattr(self, name, None)
        if old is not value and not same_value(old, value):
            setattr(self, name, value)
            self.Modified()

    def RequestData(self, request, inInfo, outInfo):  # noqa: N802 - VTK's name
        """Run :meth:`execute`, keeping its exception in :attr:`error` for :meth:`update`."""
        self.error = None
        try:
            self.execute(request, inInfo, outInfo)
        except BaseException as exc:  # noqa: BLE001 - kept and re-raised by update()
            # leave the output empty and report success to VTK, which would otherwise print the
            # failure (or an interrupt, SIGINT / SIGTERM) as a pipeline error; update() raises it instead
            self.error = exc
        return 1

    def update(self):
        """``Update()``, then raise the exception that made the execution fail, if any.

        Returns
        -------
        FacevisFilter
            ``self``, to chain ``.GetOutputDataObject(0)``.
        """
        self.Update()
        if self.error is not None:
            raise self.error
        return self
