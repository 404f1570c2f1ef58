"""roboscribe-mcp: plain-language tasks to tested robosuite scripted policies.

`with_scene_facts(env, policy_module)` wraps a robosuite env so a policy that reads scene facts (EXTRA_OBS)
runs in a plain robosuite loop.
"""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("roboscribe-mcp")
except PackageNotFoundError:  # running from a source tree that was never installed
    __version__ = "0.0.0"


def __getattr__(name: str):
    # Imported on first use, so `import roboscribe_mcp` (every CLI start) does not pay for numpy.
    if name == "with_scene_facts":
        from roboscribe_mcp.sim.scene import with_scene_facts

        return with_scene_facts
    raise AttributeError(f"module 'roboscribe_mcp' has no attribute {name!r}")


__all__ = ["__version__", "with_scene_facts"]
