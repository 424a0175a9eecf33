# posedot service image. Build from the repository root:
#   docker build -f docker/Dockerfile -t posedot .
FROM python:3.11-slim

RUN useradd --create-home --uid 10001 posedot
WORKDIR /app
COPY pyproject.toml README.md ./
COPY src ./src
COPY service ./service
COPY config ./config
RUN pip install --no-cache-dir . && mkdir -p /home/posedot/.cache && chown posedot /home/posedot/.cache

USER posedot
# numba caches compiled kernels here instead of the read-only site-packages
ENV NUMBA_CACHE_DIR=/home/posedot/.cache/numba
EXPOSE 7447
ENTRYPOINT ["posedot"]
CMD ["serve", "--config", "/app/config/posedot.toml", "--zenoh-config", "/app/config/zenoh-client.json5", "--connect", "tcp/zenoh-router:7447"]
