"""The Python API as the README shows it: ``tracer.load_scene``, ``tracer.render``."""
import subprocess
import sys


def test_tracer_render_stays_the_function_after_its_module_is_imported():
    """``tracer.render`` is both a function and a submodule's name: importing the submodule
    (as much of pic and the tests do) must not replace the function.  Run in a fresh process,
    since this one imported both long ago."""
    code = ("import tracer.render, tracer; "
            "from tracer import load_scene, render; "
            "assert callable(render) and callable(tracer.render), (render, tracer.render); "
            "r = tracer.render(load_scene('cornell'), 'main', spp=1, resolution=(4, 4)); "
            "assert r.image('gold').shape == (4, 4, 3)")
    subprocess.run([sys.executable, "-c", code], check=True, timeout=600)


def test_app_session_is_the_session_of_the_interactive_room():
    """``from app.session import Session, Settings`` (the README) gives the classes the rest of
    pic uses, not copies."""
    import app.interactive.session as real
    import app.session as public

    assert set(public.__all__) == {"Session", "SessionError", "Settings", "Snapshot"}
    for name in public.__all__:
        assert getattr(public, name) is getattr(real, name)
