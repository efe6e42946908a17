# The console on the simulated stage, for demos: `podman run -p 8000:8000 microstage-console`.
# It binds all interfaces inside the container, so it requires an access token: set
# MICROSTAGE_TOKEN, or read the generated one from the URL the container prints.
FROM python:3.11-slim-bookworm

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1

WORKDIR /src
COPY pyproject.toml README.md ./
COPY sim ./sim
COPY server ./server
COPY web ./web
# A non-editable install: the wheel carries web/ as server/static.
RUN pip install --no-cache-dir . \
    && useradd --create-home --uid 1000 stage \
    && rm -rf /src

USER 1000
WORKDIR /home/stage
# Compile the plant's numba kernels once at build time, into a cache the user owns;
# without it every start pays several seconds of compilation.
ENV NUMBA_CACHE_DIR=/home/stage/.cache/numba
RUN python -c "from sim.plant import SimulatedStage; SimulatedStage()"
VOLUME ["/home/stage/data"]
EXPOSE 8000
HEALTHCHECK --interval=30s --timeout=5s CMD ["microstage", "health", "--timeout-s", "3"]
CMD ["microstage", "serve", "--host", "0.0.0.0", "--port", "8000", "--data-dir", "/home/stage/data"]
