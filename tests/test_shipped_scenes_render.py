"""Every shipped scene and view renders at low spp with finite, non-black results."""
import numpy as np
import pytest

from tracer import load_scene
from tracer.integrator import Integrator
from tracer.render import render
from tracer.scene_file import list_scenes


@pytest.mark.parametrize("name", list_scenes())
def test_shipped_scene_renders_every_view(name):
    scene = load_scene(name)
    integ = Integrator(scene)
    assert scene.views
    for view in scene.views:
        r = render(scene, view, spp=1, resolution=(12, 12), integrator=integ)
        gold = r.image("gold")
        assert np.all(np.isfinite(gold)), (name, view)
        assert gold.mean() > 0, (name, view)
        assert r.discarded == 0
        assert (r.gbuffer.material_id >= 0).mean() > 0.9  # views look at the scene, not out of it


def test_shipped_scenes_include_the_boxes_the_office_and_the_kitchen():
    assert {"cornell", "cornell-glossy", "office", "kitchen"} <= set(list_scenes())
