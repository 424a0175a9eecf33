# posedot service image. Build from the repository root:
#   docker build -f docker/Dockerfile -t posedot .
FROM python:3.11-slim

RUN useradd --create-home --uid 10001 posedot
WORKDIR /app
COPY pyproject.toml README.md LICENSE ./
COPY src ./src
COPY service ./service
COPY config ./config
RUN pip install --no-cache-dir .

USER posedot
# numba caches compiled kernels here instead of the read-only site-packages; they are compiled
# now, at build, so that no container pays for it at start (the smoother's too: any query may ask for it)
ENV NUMBA_CACHE_DIR=/home/posedot/.cache/numba
RUN python -c "from posedot_service.warmup import warm_up; warm_up()"
# the durable history: a volume, so that a new container reads back what the last one kept
ENV POSEDOT_HISTORY__DIR=/data
USER root
RUN mkdir /data && chown posedot /data
USER posedot
VOLUME /data
# posedot only connects out (to the router): nothing to expose
# healthy: this instance (POSEDOT_INSTANCE, or every instance when unset) answers @status with health "ok"
HEALTHCHECK --interval=10s --timeout=8s --start-period=20s --retries=3 \
    CMD posedot status --instance "${POSEDOT_INSTANCE:-}" --connect tcp/zenoh-router:7447 --wait 5
ENTRYPOINT ["posedot"]
CMD ["serve", "--config", "/app/config/posedot.toml", "--zenoh-config", "/app/config/zenoh-client.json5", "--connect", "tcp/zenoh-router:7447"]
