"""force.py: the external force LagrangeBench imports from a dataset folder (`force_fn(r)`)."""

from __future__ import annotations

from bench.scenes import Scene


def force_py_text(scene: Scene) -> str | None:
    """The source of force.py for a scene with an external force, None otherwise."""
    if not scene.has_external_force:
        return None
    body = scene.force_py_body()
    return (
        f'"""External force of the {scene.name} dataset, as LagrangeBench expects it.\n\n'
        "force_fn takes one position (dim,) and returns the force per unit mass (dim,);\n"
        'LagrangeBench vmaps it over particles and uses it raw (no dt scaling)."""\n\n'
        "import jax.numpy as jnp\n\n\n"
        "def force_fn(r):\n"
        f"    {body}\n"
    )
