# twinrig: one image for the emulator, the controller (and later the supervisor).
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    MPLBACKEND=Agg \
    NUMBA_CACHE_DIR=/tmp/numba

WORKDIR /app
COPY pyproject.toml README.md LICENSE ./
COPY paper ./paper
COPY bus ./bus
COPY runtime ./runtime
COPY controller ./controller
COPY emulator ./emulator
COPY supervisor ./supervisor
COPY twinrig ./twinrig
COPY config ./config
# dependencies are pinned in pyproject.toml
RUN pip install --no-cache-dir . \
    && useradd --create-home --uid 1000 twinrig \
    && mkdir -p /out && chown twinrig /out
USER twinrig

# the compose file gives each service its command
CMD ["twinrig", "--help"]
