# nerfhub demo image: `docker build -t nerfhub . && docker run -p 8080:8080 nerfhub`
# Everything is installed through the project's own files (scripts/setup.sh and the locks).
FROM python:3.11-slim-bookworm

RUN apt-get update \
    && apt-get install -y --no-install-recommends make nodejs npm libjemalloc2 \
    && rm -rf /var/lib/apt/lists/*

WORKDIR /opt/nerfhub
COPY . .
RUN rm -rf .venv client/node_modules && scripts/setup.sh

ENV PATH="/opt/nerfhub/.venv/bin:${PATH}" \
    NERFHUB_HOME=/data
VOLUME ["/data"]
EXPOSE 8080
# Builds the built-in scene into /data/store on first start (a few minutes; resumed if
# interrupted; skipped once published), then serves it and the viewer on port 8080.
CMD ["nerfhub", "demo", "--host", "0.0.0.0", "--port", "8080"]
