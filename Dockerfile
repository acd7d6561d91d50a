# zonempc node image: the same CLI for the router, the plant and every zone controller.
#   docker build -t zonempc .
#   docker run --rm zonempc zonempc --help
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1

WORKDIR /app
COPY pyproject.toml README.md ./
COPY building ./building
COPY plant_sim ./plant_sim
COPY zone_controller ./zone_controller
COPY orchestrator ./orchestrator
RUN pip install .

# runs are written here (mount a volume to keep them)
RUN mkdir -p /runs
WORKDIR /runs
EXPOSE 7447/tcp
# SIGTERM from `docker stop` ends every node cleanly (the session is closed, the token withdrawn)
STOPSIGNAL SIGTERM
ENTRYPOINT []
CMD ["zonempc", "--help"]
