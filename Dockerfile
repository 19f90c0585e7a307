# MyoSeek control server: FastAPI + RT process + viser subject display, one container.
#   docker build -t myoseek . && docker run -p 8000:8000 -p 127.0.0.1:8080:8080 -v myoseek-data:/data myoseek
# Configuration by MYOSEEK_* environment variables (see backend/settings.py); docker-compose.yml
# adds PostgreSQL.
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1

WORKDIR /app
COPY pyproject.toml README.md ./
COPY core ./core
COPY backend ./backend
COPY hardware ./hardware
RUN pip install . \
    && useradd --create-home --uid 1000 myoseek \
    && mkdir -p /data \
    && chown myoseek /data
# Served as static files at / (not part of the Python package).
COPY frontend ./frontend
COPY protocols ./protocols

USER myoseek
ENV MYOSEEK_DATABASE_URL=sqlite:////data/myoseek.db \
    MYOSEEK_DATA_DIR=/data \
    MYOSEEK_VISER_HOST=0.0.0.0 \
    MYOSEEK_FRONTEND_DIR=/app/frontend
VOLUME ["/data"]
# 8000: console + REST + websocket; 8080: viser subject display. viser listens on all the
# container's interfaces (MYOSEEK_VISER_HOST above) so a port mapping reaches it; it has no
# authentication, so publish it on the host's loopback only: -p 127.0.0.1:8080:8080
EXPOSE 8000 8080
HEALTHCHECK --interval=30s --timeout=5s --start-period=60s \
    CMD python -c "import urllib.request, sys; sys.exit(urllib.request.urlopen('http://127.0.0.1:8000/api/health', timeout=4).status != 200)"
CMD ["myoseek", "serve", "--host", "0.0.0.0"]
