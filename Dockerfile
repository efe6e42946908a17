# The microstage console. `docker compose up` runs it against the GCS controller emulator
# (compose.yaml); alone it serves the simulated stage:
#   docker run -p 8000:8000 -e MICROSTAGE_TOKEN="$MICROSTAGE_TOKEN" localhost/microstage-console:dev
# It binds all interfaces inside the container, so it requires a token: MICROSTAGE_TOKEN
# (16 characters or more), or the generated one printed in the log. Settings come from
# MICROSTAGE_* variables (the port from MICROSTAGE_PORT, which the health check follows).
# It starts as root only to give the data directory to the user `stage` (1000:1000), then
# drops root (docker/entrypoint.sh); under `--user` or Kubernetes' runAsUser it runs as given.

# Stage 1: the project's wheel, built with the pinned hatchling; only the wheel leaves it.
FROM python:3.11-slim-bookworm AS wheel
WORKDIR /src
COPY requirements/build.lock requirements/
RUN python -m pip install --no-cache-dir --require-hashes --only-binary=:all: \
        -r requirements/build.lock
COPY pyproject.toml README.md ./
COPY sim sim
COPY server server
COPY web web
RUN python -m pip wheel --no-cache-dir --no-deps --no-build-isolation --wheel-dir /wheels .

# Stage 2: the runtime. Dependencies first, from the hashed lock, in a layer of their own,
# so an edit of the source reinstalls only the project's wheel. The static settings come
# before them: a build after an edit then has little more to do than that one layer.
FROM python:3.11-slim-bookworm
ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    VIRTUAL_ENV=/opt/venv \
    NUMBA_CACHE_DIR=/home/stage/.cache/numba \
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
# A venv without pip: the base image's pip installs into it. The test suites that NumPy,
# SciPy and Numba ship (65 MB) are never imported at run time.
RUN python -m venv --without-pip /opt/venv \
    && python -m pip --python /opt/venv/bin/python install --no-cache-dir --no-deps \
        --require-hashes --only-binary=:all: -r /tmp/runtime.lock \
    && rm /tmp/runtime.lock \
    && find /opt/venv/lib/python3*/site-packages/numpy /opt/venv/lib/python3*/site-packages/scipy \
        /opt/venv/lib/python3*/site-packages/numba -depth -type d -name tests -exec rm -rf {} +

COPY docker/entrypoint.sh docker/healthcheck.py /usr/local/lib/microstage/
COPY --from=wheel /wheels /tmp/wheels
# Compile the plant's numba kernels once, at build time, into a cache `stage` owns; without
# it every start pays seconds of compilation. Group 0 gets the owner's rights so that an
# arbitrary non-root UID (OpenShift runs one in group 0) can use the cache and the data dir.
RUN python -m pip --python /opt/venv/bin/python install --no-cache-dir --no-deps --no-index \
        /tmp/wheels/*.whl \
    && rm -rf /tmp/wheels \
    && /opt/venv/bin/python -c "from sim.plant import SimulatedStage; SimulatedStage()" \
    && mkdir -p /home/stage/data \
    && chown -R 1000:0 /home/stage \
    && chmod -R g=u /home/stage
# Last: before this, `python` is the base image's, whose pip installs into the venv. The
# VOLUME comes after the directory is made (a build step's later changes under it are lost).
ENV PATH=/opt/venv/bin:$PATH
VOLUME ["/home/stage/data"]
