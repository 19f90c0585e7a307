# MyoSeek for a lab: the server (simulated rig unless MYOSEEK_RIG says otherwise) + PostgreSQL 16.
#
#   MYOSEEK_DB_PASSWORD=... MYOSEEK_ADMIN_PASSWORD=... docker compose up -d
#   console: http://localhost:8000/      subject display: http://localhost:8080/
#
# The subject display (viser, 8080) has no authentication: it is published on the host's
# loopback only. To show it on another screen, see docs/SAFETY.md ("Exposing the subject
# display"): an authenticating reverse proxy, an SSH tunnel, or MYOSEEK_VISER_PUBLISH.
#
# Without MYOSEEK_ADMIN_PASSWORD the first start prints a random admin password once
# (`docker compose logs app`). Database data live on the `pgdata` volume.
services:
  db:
    image: postgres:16
    environment:
      POSTGRES_USER: myoseek
      POSTGRES_PASSWORD: ${MYOSEEK_DB_PASSWORD:?set MYOSEEK_DB_PASSWORD}
      POSTGRES_DB: myoseek
    volumes:
      - pgdata:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U myoseek -d myoseek"]
      interval: 5s
      timeout: 5s
      retries: 20
    restart: unless-stopped

  app:
    build: .
    depends_on:
      db:
        condition: service_healthy
    environment:
      MYOSEEK_DATABASE_URL: postgresql+psycopg://myoseek:${MYOSEEK_DB_PASSWORD}@db:5432/myoseek
      MYOSEEK_ADMIN_PASSWORD: ${MYOSEEK_ADMIN_PASSWORD:-}
      # optional: the token signing key; otherwise generated once into /data/secret_key
      MYOSEEK_SECRET_KEY: ${MYOSEEK_SECRET_KEY:-}
      MYOSEEK_WS_RATE_HZ: ${MYOSEEK_WS_RATE_HZ:-30}
      # inside the container viser must listen on all interfaces for the port mapping below;
      # the mapping publishes it on the host's loopback only
      MYOSEEK_VISER_HOST: 0.0.0.0
      # the token signing key file (secret_key, mode 0600) lives here, not in the database
      MYOSEEK_DATA_DIR: /data
    command: ["myoseek", "serve", "--host", "0.0.0.0", "--rig", "${MYOSEEK_RIG:-sim}"]
    ports:
      - "8000:8000"
      - "${MYOSEEK_VISER_PUBLISH:-127.0.0.1:8080}:8080"
    # lets the RT process ask for SCHED_FIFO (it logs and carries on without it)
    volumes:
      - appdata:/data
    cap_add:
      - SYS_NICE
    restart: unless-stopped

volumes:
  pgdata:
  appdata:
