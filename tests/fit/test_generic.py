"""The generic mesh's marker arrays: mesh_marker_names and marker_nodes (the one lookup of marker nodes)."""

from __future__ import annotations

import numpy as np
import pytest
import pyvista as pv

from facevis.errors import InputError
from facevis.fit.generic import marker_nodes, mesh_marker_names, read_generic, refine_generic


def _mesh():
    mesh = pv.PolyData(np.arange(15.0).reshape(5, 3))
    mesh.point_data["marker"] = np.array([-1, 1, -1, 0, 2], dtype=np.int32)
    mesh.field_data["marker_names"] = np.array(["ULC", "LLC", "CHN"])
    return mesh


def test_marker_nodes_in_the_order_asked():
    mesh = _mesh()
    assert mesh_marker_names(mesh) == ["ULC", "LLC", "CHN"]
    np.testing.assert_array_equal(marker_nodes(mesh, ["CHN", "ULC", "LLC"]), [4, 3, 1])
    assert marker_nodes(mesh, []).shape == (0,)
    assert marker_nodes(mesh, ("LLC",)).dtype == np.int64


def test_a_vtk_mesh_is_taken_too():
    from vtkmodules.vtkCommonDataModel import vtkPolyData

    raw = vtkPolyData()
    raw.DeepCopy(_mesh())
    np.testing.assert_array_equal(marker_nodes(raw, ["LLC"]), [1])


def test_a_name_not_on_the_mesh_is_named_or_skipped():
    mesh = _mesh()
    with pytest.raises(InputError, match="a.vtp: markers JWR, XYZ have no node on the mesh"):
        marker_nodes(mesh, ["LLC", "JWR", "XYZ"], who="a.vtp")
    np.testing.assert_array_equal(marker_nodes(mesh, ["JWR", "ULC"], missing="skip"), [-1, 3])
    with pytest.raises(InputError, match="missing must be"):
        marker_nodes(mesh, ["ULC"], missing="ignore")
    with pytest.raises(InputError, match="not one str"):
        marker_nodes(mesh, "ULC")


def test_damaged_marker_arrays_are_refused():
    mesh = _mesh()
    twice = mesh.copy()
    twice.point_data["marker"] = np.array([1, 1, -1, 0, 2], dtype=np.int32)
    with pytest.raises(InputError, match="marker 'LLC' is on two nodes"):
        marker_nodes(twice, ["LLC"])
    beyond = mesh.copy()
    beyond.point_data["marker"] = np.array([-1, 1, -1, 0, 7], dtype=np.int32)
    with pytest.raises(InputError, match="marker index 7 but only 3 marker_names"):
        marker_nodes(beyond, ["LLC"])
    no_names = mesh.copy()
    no_names.field_data.clear()
    with pytest.raises(InputError, match="no 'marker_names' field data"):
        mesh_marker_names(no_names)
    with pytest.raises(InputError, match="no 'marker_names' field data"):
        marker_nodes(no_names, ["LLC"])
    no_marker = mesh.copy()
    del no_marker.point_data["marker"]
    with pytest.raises(InputError, match="no 'marker' point array"):
        marker_nodes(no_marker, ["LLC"])
    with pytest.raises(InputError, match="expected a mesh"):
        marker_nodes("mesh.vtp", ["LLC"])


def test_the_speakers_generic_mesh_keeps_its_marker_nodes_when_refined(speaker_dir):
    from facevis.io.session import load_session

    s = load_session(speaker_dir)
    generic = read_generic(s.generic_mesh, s.generic_contours)
    names = mesh_marker_names(generic.mesh)
    nodes = marker_nodes(generic.mesh, names)
    assert len(set(nodes.tolist())) == len(names)
    fine = refine_generic(generic, max_edge_mm=3.0)
    np.testing.assert_array_equal(marker_nodes(fine.mesh, names), nodes)
