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
VOLUME ["/home/stage/data"]
EXPOSE 8000
HEALTHCHECK --interval=30s --timeout=3s CMD ["python", "-c", "import urllib.request,sys; sys.exit(urllib.request.urlopen('http://127.0.0.1:8000/api/health').status != 200)"]
CMD ["microstage", "serve", "--host", "0.0.0.0", "--port", "8000", "--data-dir", "/home/stage/data"]
