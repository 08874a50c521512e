# tirevs, the virtual tire sensor, as a container next to SocketCAN can0.
#
#   docker build -f docker/Dockerfile -t tirevs:0.1.0 .            (from the repository root)
#   docker compose -f docker/compose.yaml up -d                    (host network, see there)
#
# Two stages: "build" makes the wheel and a virtual environment with it and its dependencies,
# the final stage copies only that environment. Every dependency installs from a binary wheel
# (--only-binary), on linux/amd64 and linux/arm64 alike, so no compiler is needed in either
# stage. tests/test_deploy.py builds the same wheel the same way and runs it as a non-root
# user from a fresh virtual environment.

ARG PYTHON_IMAGE=python:3.11-slim-bookworm

FROM ${PYTHON_IMAGE} AS build
ENV PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1
WORKDIR /src
COPY pyproject.toml README.md ./
COPY tirevs ./tirevs
# the wheel's package data: tirevs/share/{configs,dbc} link to these (tirevs.resources)
COPY configs ./configs
COPY dbc ./dbc
RUN python -m pip wheel --no-deps --wheel-dir /wheels . \
 && python -m venv /opt/tirevs \
 && /opt/tirevs/bin/pip install --only-binary=:all: /wheels/tirevs-*.whl

FROM ${PYTHON_IMAGE}
LABEL org.opencontainers.image.title="tirevs" \
      org.opencontainers.image.description="Virtual tire sensor for trucks on a J1939 CAN bus" \
      org.opencontainers.image.licenses="MIT"
# A fixed uid so that volumes and the compose file can name it. The state and cache folders
# are volumes in compose.yaml (a new named volume takes the owner of the folder it mounts
# over); /run/tirevs holds the status file.
RUN useradd --system --no-log-init --uid 10001 --user-group --home-dir /var/lib/tirevs \
        --shell /usr/sbin/nologin tirevs \
 && install -d -o tirevs -g tirevs -m 0755 /run/tirevs /var/lib/tirevs /var/cache/tirevs
COPY --from=build /opt/tirevs /opt/tirevs
COPY configs /usr/local/share/tirevs/configs
COPY dbc /usr/local/share/tirevs/dbc
COPY docker/tirevs.yaml /etc/tirevs/tirevs.yaml
# numba caches its compiled code beside the sources by default, which this user cannot write:
# without a writable NUMBA_CACHE_DIR every tirevs command fails at import
ENV PATH=/opt/tirevs/bin:$PATH \
    NUMBA_CACHE_DIR=/var/cache/tirevs/numba \
    PYTHONUNBUFFERED=1
USER 10001:10001
WORKDIR /var/lib/tirevs
# the daemon rewrites /run/tirevs/status.json every second (service.status_file of the
# config); `tirevs health` judges it: fresh, process alive, inputs arriving, a wheel valid,
# frames sent. --start-period covers the compilation at the first start.
HEALTHCHECK --interval=30s --timeout=10s --start-period=120s --retries=3 \
    CMD ["tirevs", "health", "/etc/tirevs/tirevs.yaml"]
# exec form: tirevs is the process that receives SIGTERM (docker stop), and stops cleanly
ENTRYPOINT ["tirevs", "run"]
CMD ["/etc/tirevs/tirevs.yaml"]
