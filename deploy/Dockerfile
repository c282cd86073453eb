# The image deploy/compose.yaml runs: the workspace installed from its lock file, and what the
# sim's sandbox needs from the system (util-linux for unshare/setpriv, libseccomp).
# Build from the repository root: docker build -f deploy/Dockerfile -t triplebus:latest .
FROM python:3.11-slim-bookworm
RUN apt-get update \
    && apt-get install -y --no-install-recommends util-linux libseccomp2 openssl \
    && rm -rf /var/lib/apt/lists/* \
    && pip install --no-cache-dir uv \
    && useradd --system --home-dir /var/lib/triplebus --create-home triplebus
WORKDIR /src
COPY . .
# The same install as docs/DEPLOY.md's for systemd: a venv at /opt/triplebus.
RUN UV_PROJECT_ENVIRONMENT=/opt/triplebus uv sync --frozen --no-dev --no-editable \
    && chown -R triplebus:triplebus /var/lib/triplebus
ENV PATH=/opt/triplebus/bin:$PATH
USER triplebus
WORKDIR /var/lib/triplebus
