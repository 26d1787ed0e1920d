"""FacevisFilter: the one base of facevis's VTK algorithms (exceptions reach the caller, options re-execute once)."""

from __future__ import annotations

import numpy as np
import pytest
import pyvista as pv
from vtkmodules.vtkCommonDataModel import vtkPolyData

from facevis.errors import InputError
from facevis.evaluation.filter import MarkerErrorField
from facevis.fit.filters import FeatureMorphFilter, ScanSampler
from facevis.kinematics.synthesis import BlendShapes
from facevis.vtkfilter import FacevisFilter, same_value


class Shift(FacevisFilter):
    """Moves the input's points by ``offset``; fails on a negative one."""

    def __init__(self):
        super().__init__(nInputPorts=1, inputType="vtkPolyData", nOutputPorts=1, outputType="vtkPolyData")
        self.offset = 0.0
        self.runs = 0

    def SetOffset(self, offset):  # noqa: N802
        self.set_parameter("offset", float(offset))

    def execute(self, request, inInfo, outInfo):
        self.runs += 1
        if self.offset < 0:
            raise InputError(f"Shift: negative offset {self.offset}")
        mesh = pv.wrap(vtkPolyData.GetData(inInfo[0])).copy()
        mesh.points = mesh.points + self.offset
        vtkPolyData.GetData(outInfo).ShallowCopy(mesh)


def test_update_raises_the_exception_of_the_execution_and_recovers():
    f = Shift()
    f.SetInputDataObject(0, pv.PolyData(np.zeros((2, 3))))
    f.SetOffset(-1)
    with pytest.raises(InputError, match="negative offset"):
        f.update()
    assert isinstance(f.error, InputError)
    f.SetOffset(2)
    out = pv.wrap(f.update().GetOutputDataObject(0))
    assert f.error is None
    np.testing.assert_allclose(out.points, 2.0)


def test_an_equal_option_does_not_execute_again():
    f = Shift()
    f.SetInputDataObject(0, pv.PolyData(np.zeros((2, 3))))
    f.SetOffset(1)
    f.update()
    f.SetOffset(1.0)
    f.update()
    assert f.runs == 1
    f.SetOffset(3)
    f.update()
    assert f.runs == 2


def test_an_interrupt_during_execution_reaches_the_caller_too():
    class Interrupted(Shift):
        def execute(self, request, inInfo, outInfo):
            raise KeyboardInterrupt

    f = Interrupted()
    f.SetInputDataObject(0, pv.PolyData(np.zeros((2, 3))))
    with pytest.raises(KeyboardInterrupt):
        f.update()


def test_same_value_compares_json_objects_arrays_and_plain_values():
    class Doc:
        def __init__(self, d):
            self.d = d

        def to_json(self):
            return self.d

    assert same_value(Doc({"a": 1, "b": [2]}), Doc({"b": [2], "a": 1}))
    assert not same_value(Doc({"a": 1}), Doc({"a": 2}))
    assert same_value(2.0, 2) and not same_value(None, 0.0)
    assert not same_value(np.zeros(3), np.zeros(3))                   # not one bool: counts as changed


@pytest.mark.parametrize("cls", [FeatureMorphFilter, ScanSampler, BlendShapes, MarkerErrorField])
def test_every_facevis_algorithm_is_a_facevis_filter(cls):
    assert issubclass(cls, FacevisFilter)
