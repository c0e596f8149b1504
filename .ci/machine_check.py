"""What this machine computes with, printed before the tests so that a failure elsewhere can be read from its log:
the CPU, the BLAS and OpenMP libraries numpy and torch load (threadpoolctl), torch's build, the thread counts and
the environment variables that change them."""

import os
import platform

import numpy as np
import torch


def cpu_model() -> str:
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


print(f"machine: {cpu_model()}, {os.cpu_count()} CPUs, {platform.platform()}, Python {platform.python_version()}")
print(f"numpy {np.__version__}, torch {torch.__version__}: torch threads {torch.get_num_threads()}, "
      f"interop {torch.get_num_interop_threads()}")
for k in ("OPENBLAS_CORETYPE", "OPENBLAS_L2_SIZE", "OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    print(f"  {k}={os.environ.get(k, '(unset)')}")
try:
    from threadpoolctl import threadpool_info

    for lib in threadpool_info():
        print(f"  {lib.get('user_api')}: {lib.get('internal_api')} {lib.get('version')} "
              f"({lib.get('architecture', '-')}), {lib.get('num_threads')} threads, {lib.get('filepath')}")
except ImportError:
    print("  threadpoolctl not installed: no BLAS listing")
cfg = torch.__config__.show()
keep = [line.strip(" -") for line in cfg.splitlines()
        if any(k in line for k in ("CPU capab", "OpenMP", "LAPACK is", "MKL")) and "Build settings" not in line]
keep += [f for f in cfg.replace(",", "\n").split() if f.startswith(("BLAS_INFO=", "LAPACK_INFO="))]
print("torch build: " + "; ".join(keep))
