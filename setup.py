"""Builds the ``sgn._C`` extension against the installed torch (CPU; CUDA when torch has it and nvcc exists).

Install: ``pip install torch==2.13.0 && pip install --no-build-isolation -e .``
"""

import glob
import os

from setuptools import find_packages, setup
from torch.utils.cpp_extension import CUDA_HOME, BuildExtension, CppExtension, CUDAExtension

import torch

HERE = os.path.dirname(os.path.abspath(__file__))


def extension():
    sources = sorted(glob.glob("csrc/**/*.cpp", recursive=True))
    cuda_sources = sorted(glob.glob("csrc/**/*.cu", recursive=True))
    want_cuda = os.environ.get("SGN_FORCE_CPU", "0") != "1" and torch.version.cuda is not None and CUDA_HOME is not None
    cxx = ["-O3", "-std=c++17", "-fopenmp"]
    define = []
    if want_cuda and cuda_sources:
        define.append(("SGN_WITH_CUDA", None))
        return CUDAExtension("sgn._C", sources + cuda_sources, include_dirs=[os.path.join(HERE, "csrc")],
                             define_macros=define, extra_compile_args={"cxx": cxx, "nvcc": ["-O3"]},
                             extra_link_args=["-fopenmp"])
    return CppExtension("sgn._C", sources, include_dirs=[os.path.join(HERE, "csrc")], define_macros=define,
                        extra_compile_args={"cxx": cxx}, extra_link_args=["-fopenmp"])


setup(
    ext_modules=[extension()],
    cmdclass={"build_ext": BuildExtension.with_options(use_ninja=True)},
    packages=find_packages(include=["sgn", "sgn.*"]),
)
