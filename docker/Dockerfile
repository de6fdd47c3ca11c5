# One slim image for every swarmform role; the role is the command:
#   docker run --rm swarmform:latest agent --config /etc/swarmform/swarm.toml --id uav1 ...
#   (router | agent | operator | monitor | simvehicle | record | replay | report | ...)
# Build from the repository root:  docker build -f docker/Dockerfile -t swarmform:latest .
#
# Two stages: wheels are built with the compilers of the full image, the runtime stage only
# installs them (no build tools, no pip cache). iproute2 provides `tc` for the compose `netem`
# profile's sidecars (they run as root with NET_ADMIN; every swarm service runs as `swarm`).

FROM python:3.11-slim AS build
WORKDIR /src
COPY pyproject.toml README.md ./
COPY swarmform ./swarmform
RUN pip wheel --no-cache-dir --wheel-dir /wheels .

FROM python:3.11-slim
ARG UID=10001
RUN apt-get update \
    && apt-get install -y --no-install-recommends iproute2 \
    && rm -rf /var/lib/apt/lists/* \
    && useradd --uid "${UID}" --create-home --shell /usr/sbin/nologin swarm \
    && mkdir -p /data /etc/swarmform \
    && chown swarm:swarm /data
COPY --from=build /wheels /wheels
RUN pip install --no-cache-dir /wheels/*.whl && rm -rf /wheels
COPY configs /opt/swarmform/configs
ENV PYTHONUNBUFFERED=1 \
    MPLBACKEND=Agg \
    MPLCONFIGDIR=/tmp/matplotlib
USER swarm
WORKDIR /data
# Zenoh router; MAVLink simvehicles listen on 5760+10k.
EXPOSE 7447
ENTRYPOINT ["swarmform"]
CMD ["--help"]
