# The microstage console in containers (Docker Compose or podman-compose).
#
#   docker compose up                          the console on an emulated PI GCS 2.0 controller
#   docker compose --profile sim up console-sim   the console on the simulated stage alone
#
# Open http://127.0.0.1:8000/?token=$MICROSTAGE_TOKEN, or, with MICROSTAGE_TOKEN unset, the
# URL with the generated token that the console prints (`docker compose logs console`).
# CONSOLE_PORT changes the published port. The store lives on the named volume
# `microstage-data`; `docker compose down -v` deletes it.

x-console-image: &console-image
  image: localhost/microstage-console:dev
  build: .

services:
  # The controller emulator: reachable only on the compose network, as emulator:50000.
  emulator:
    <<: *console-image
    command: ["microstage", "emulate", "--host", "0.0.0.0", "--port", "50000"]
    healthcheck:
      # Listening, checked without connecting: the controller takes one client at a time.
      test: ["CMD", "python", "-I", "-S", "/usr/local/lib/microstage/healthcheck.py",
             "--listening", "50000"]
      interval: 5s
      timeout: 3s
      start_period: 30s
      retries: 3

  console:
    <<: *console-image
    command: ["microstage", "serve", "--stage", "gcs", "--gcs-address", "emulator:50000",
              "--host", "0.0.0.0"]
    depends_on:
      emulator:
        condition: service_healthy
    environment:
      MICROSTAGE_TOKEN: ${MICROSTAGE_TOKEN:-}
    ports:
      - "${CONSOLE_PORT:-8000}:8000"
    volumes:
      - microstage-data:/home/stage/data

  # The same console on the simulated stage, without the emulator.
  console-sim:
    <<: *console-image
    profiles: ["sim"]
    command: ["microstage", "serve", "--stage", "sim", "--host", "0.0.0.0"]
    environment:
      MICROSTAGE_TOKEN: ${MICROSTAGE_TOKEN:-}
    ports:
      - "${CONSOLE_PORT:-8000}:8000"
    volumes:
      - microstage-data:/home/stage/data

volumes:
  microstage-data:
