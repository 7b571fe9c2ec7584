"""The compiled steady-state cycle (rig/loop/_fastcycle.c); the project itself is pyproject.toml.

Optional: without a C compiler the package installs without it and the loop
runs its Python cycle (the reference the compiled one reproduces).
"""

from setuptools import Extension, setup

setup(
    ext_modules=[
        Extension(
            "rig.loop._fastcycle",
            ["rig/loop/_fastcycle.c"],
            # the float arithmetic is the IEEE sequence of the Python cycle: no fused multiply-add
            extra_compile_args=["-O2", "-ffp-contract=off", "-fno-fast-math"],
            optional=True,
        )
    ]
)
