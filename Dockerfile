# The microstage console. `docker compose up` runs it against the GCS controller emulator
# (compose.yaml); alone it serves the simulated stage:
#   docker run -p 8000:8000 -e MICROSTAGE_TOKEN="$MICROSTAGE_TOKEN" localhost/microstage-console:dev
# It binds all interfaces inside the container, so it requires a token: MICROSTAGE_TOKEN
# (16 characters or more), or the generated one printed in the log. Settings come from
# MICROSTAGE_* variables (the port from MICROSTAGE_PORT, which the health check follows).
# It starts as root only to give the data directory to the user `stage` (1000:1000), then
# drops root (docker/entrypoint.sh); under `--user` or Kubernetes' runAsUser it runs as given.
# The runtime carries what the console imports: the plant kernel arrives compiled (stage 3),
# without numba, llvmlite, SciPy or a C compiler.

# On vfs storage (scripts/container-smoke.sh) every step copies its stage's whole tree, even
# when cached: the stages below keep their steps few.

# Stage 1: the project's wheel, built with the pinned hatchling; only the wheel leaves it.
# The context is what .dockerignore lets through: the sources, the locks, docker/.
FROM python:3.11-slim-bookworm AS wheel
COPY requirements/build.lock /tmp/build.lock
RUN python -m pip install --no-cache-dir --require-hashes --only-binary=:all: \
        -r /tmp/build.lock
COPY . /src
RUN python -m pip wheel --no-cache-dir --no-deps --no-build-isolation --wheel-dir /wheels /src

# Stage 2: the runtime's dependencies from the hashed lock, in a layer of their own, so an
# edit of the source reinstalls only the project's wheel. The kernel stage builds on this
# very layer: the extension is compiled against the numpy it runs with. The static
# settings come first: on vfs storage every later step copies the whole tree, so the
# runtime stage after this one has only the steps that carry files.
FROM python:3.11-slim-bookworm AS deps
ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    VIRTUAL_ENV=/opt/venv \
    PATH=/opt/venv/bin:$PATH \
    MICROSTAGE_DATA_DIR=/home/stage/data \
    MICROSTAGE_HOST=0.0.0.0
RUN setpriv --version >/dev/null \
    && groupadd --gid 1000 stage \
    && useradd --uid 1000 --gid 1000 --create-home --shell /usr/sbin/nologin stage
WORKDIR /home/stage
EXPOSE 8000
# Stdlib only (no site-packages scanned): tens of milliseconds, not the CLI's seconds.
HEALTHCHECK --interval=10s --timeout=3s --start-period=60s --retries=3 \
    CMD ["python", "-I", "-S", "/usr/local/lib/microstage/healthcheck.py"]
ENTRYPOINT ["/usr/local/lib/microstage/entrypoint.sh"]
CMD ["microstage", "serve"]
COPY requirements/runtime.lock /tmp/runtime.lock
# A venv without pip: the base image's pip installs into it, run by the base interpreter
# the venv links to (`python` on PATH is the venv's). NumPy's test suite is never
# imported at run time.
RUN python -m venv --without-pip /opt/venv \
    && "$(readlink -f /opt/venv/bin/python)" -m pip --python /opt/venv/bin/python install \
        --no-cache-dir --no-deps --require-hashes --only-binary=:all: -r /tmp/runtime.lock \
    && rm /tmp/runtime.lock \
    && find /opt/venv/lib/python3*/site-packages/numpy -depth -type d -name tests \
        -exec rm -rf {} +

# Stage 3: the plant kernel compiled ahead of time (sim/plant/aot.py, numba.pycc) for the
# portable x86-64-v3 level, not this build machine's CPU. numba, llvmlite and the C and C++
# compilers (numba.pycc probes for both) stay here; only the extension and its manifest
# leave. The official image ships Python's headers; a Debian python (the stand-in base of
# scripts/container-smoke.sh) gets them from libpython3-dev.
# kernel.lock is runtime.lock plus the kernel extra: what this stage adds is numba,
# llvmlite and setuptools (numba.pycc drives the compiler with it).
FROM deps AS kernel
COPY requirements/kernel.lock /tmp/kernel.lock
# hadolint ignore=DL3008
RUN apt-get update \
    && apt-get install -y --no-install-recommends gcc g++ libc6-dev \
    && include=$(python -c 'import sysconfig; print(sysconfig.get_paths()["include"])') \
    && if [ ! -e "$include/Python.h" ]; then \
        apt-get install -y --no-install-recommends libpython3-dev; fi \
    && rm -rf /var/lib/apt/lists/* \
    && "$(readlink -f /opt/venv/bin/python)" -m pip --python /opt/venv/bin/python install \
        --no-cache-dir --no-deps --require-hashes --only-binary=:all: -r /tmp/kernel.lock
COPY sim /src/sim
RUN PYTHONPATH=/src NUMBA_CACHE_DIR=/tmp/numba python -m sim.plant.aot /kernel

# Stage 4: the runtime: the dependency layer, the entrypoint, the wheel and the kernel.
FROM deps
COPY docker/entrypoint.sh docker/own_data_dir.py docker/healthcheck.py /usr/local/lib/microstage/
COPY --from=wheel /wheels /tmp/wheels
COPY --from=kernel /kernel /tmp/kernel
# The extension goes where the installed package looks for it (sim.plant.aot.cache_dir,
# root-owned: the console cannot rewrite the code it runs); binding it here fails the
# build, naming why, if the runtime cannot load it. Group 0 gets the owner's rights on the
# data dir so that an arbitrary non-root UID (OpenShift runs one in group 0) can use it.
RUN "$(readlink -f /opt/venv/bin/python)" -m pip --python /opt/venv/bin/python install \
        --no-cache-dir --no-deps --no-index /tmp/wheels/*.whl \
    && mv /tmp/kernel/* "$(python -c 'from sim.plant import aot; print(aot.cache_dir())')" \
    && rm -rf /tmp/wheels /tmp/kernel \
    && python -c "from sim.plant import SimulatedStage, bind; SimulatedStage(); \
assert bind().backend == 'aot', bind().backend" \
    && mkdir -p /home/stage/data \
    && chown -R 1000:0 /home/stage \
    && chmod -R g=u /home/stage
# After the directory is made: a build step's later changes under a volume are lost.
VOLUME ["/home/stage/data"]
