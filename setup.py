"""Build hook for the one compiled part of dkpos: the fused CPU particle-filter frame.

Everything else is in pyproject.toml. The extension is optional: without a C compiler the
install still succeeds and the particle filter runs its pure-torch path (same results up to
round-off, about half the speed on the benchmark).
"""

from setuptools import Extension, setup

setup(
    ext_modules=[
        Extension(
            "dkpos.tracking._native",
            ["dkpos/tracking/_native.c"],
            depends=["dkpos/tracking/_native_step.h"],
            # -O3 vectorises the loops; -fno-trapping-math lets it turn selects into blends (no
            # FP exception is ever read); -ffp-contract=off keeps a*b+c unfused, so the AVX2 and
            # the baseline clone give the same bits. No -ffast-math: the NaN and infinity tests stay.
            extra_compile_args=["-O3", "-fno-trapping-math", "-ffp-contract=off"],
            optional=True,
        )
    ]
)
