# The live bearing twin: a Zenoh router (official image) and one service per node.
#   python -m twin.service.auth --env-file secrets/twin.env   # once: the stream key the nodes sign with
#   docker compose up --build        # recordings appear in ./recordings/
# Outside clients connect to tcp/127.0.0.1:7447 and subscribe to twin/roller_loads/**, twin/health/**, twin/alerts/**.
name: bearing-twin

x-node: &node
  build: .
  image: bearing-twin:0.1.0
  restart: unless-stopped
  init: true
  stop_signal: SIGTERM
  stop_grace_period: 30s
  # the run's stream key (TWIN_KEY=<hex>, a 0600 file made by `python -m twin.service.auth --env-file ...`): every
  # node signs what it publishes and rejects what is not signed with it (unauthenticated)
  env_file: ./secrets/twin.env

services:
  zenoh:
    # zenohd, same release as the eclipse-zenoh Python package the nodes use
    image: eclipse/zenoh:1.10.2
    command: ["--listen", "tcp/0.0.0.0:7447", "--no-multicast-scouting", "--rest-http-port", "8000"]
    ports:
      - "127.0.0.1:7447:7447"  # this host only; write another address here to serve other machines
    restart: unless-stopped
    init: true
    healthcheck:
      test: ["CMD", "wget", "-q", "-O", "-", "http://127.0.0.1:8000/@/*/router"]
      interval: 5s
      timeout: 3s
      retries: 10
      start_period: 5s

  infer:
    <<: *node
    command: ["twin-infer", "--mode", "client", "--connect", "tcp/zenoh:7447", "--bearing-id", "b0", "--model", "default"]
    depends_on:
      zenoh:
        condition: service_healthy
    healthcheck:
      test: ["CMD", "twin-health", "--connect", "tcp/zenoh:7447", "--node", "infer",
             "--bearing-id", "b0"]
      interval: 10s
      timeout: 8s
      retries: 6
      start_period: 60s

  viz:
    <<: *node
    command: ["twin-viz", "--mode", "client", "--connect", "tcp/zenoh:7447", "--bearing-id", "b0",
              "--record", "/recordings/twin-{start}.rrd"]
    volumes:
      - ./recordings:/recordings
    depends_on:
      zenoh:
        condition: service_healthy
    healthcheck:
      test: ["CMD", "twin-health", "--connect", "tcp/zenoh:7447", "--node", "viz",
             "--bearing-id", "b0"]
      interval: 10s
      timeout: 8s
      retries: 6
      start_period: 30s

  monitor:
    <<: *node
    # condition monitoring: health on twin/health/b0 once a second, alerts on twin/alerts/b0
    command: ["twin-monitor", "--mode", "client", "--connect", "tcp/zenoh:7447", "--bearing-id", "b0", "--window", "3",
              "--period", "1", "--s0-limit", "2"]
    depends_on:
      zenoh:
        condition: service_healthy
    healthcheck:
      test: ["CMD", "twin-health", "--connect", "tcp/zenoh:7447", "--node", "monitor",
             "--bearing-id", "b0"]
      interval: 10s
      timeout: 8s
      retries: 6
      start_period: 30s

  sim:
    <<: *node
    command: ["twin-sim", "--mode", "client", "--connect", "tcp/zenoh:7447", "--bearing-id", "b0", "--profile", "paper",
              "--load", "13000", "--speed-rpm", "3000", "--speed", "1"]
    depends_on:
      # start streaming only when the estimator, the monitor and the recorder listen, so no block is lost
      infer:
        condition: service_healthy
      monitor:
        condition: service_healthy
      viz:
        condition: service_healthy
    healthcheck:
      test: ["CMD", "twin-health", "--connect", "tcp/zenoh:7447", "--node", "sim",
             "--bearing-id", "b0"]
      interval: 10s
      timeout: 8s
      retries: 6
      start_period: 30s

  # -- a fleet (docker compose --profile fleet up --build): two production lines of 10 bearings each (ids l1-0 ..
  # l1-9 and l2-0 .. l2-9, the fleet spread of `twin up --bearings`), one inference replica per line on its own
  # key-expression shard, one recorder (bearings/<id>/ of one file) and one monitor for both lines. On several
  # hosts: run a zenohd per host connected to the others (--connect tcp/<other-host>:7447) and point each service
  # at its host's router; see the README's "A fleet of bearings".
  infer-l1:
    <<: *node
    profiles: ["fleet"]
    command: ["twin-infer", "--connect", "tcp/zenoh:7447", "--select", "twin/state/l1-$$*", "--name", "infer-l1",
              "--model", "default"]
    depends_on:
      zenoh:
        condition: service_healthy
    healthcheck: &fleet-infer-health
      test: ["CMD", "twin-health", "--connect", "tcp/zenoh:7447", "--node", "infer", "--bearing-id", "infer-l1"]
      interval: 10s
      timeout: 8s
      retries: 6
      start_period: 60s

  infer-l2:
    <<: *node
    profiles: ["fleet"]
    command: ["twin-infer", "--connect", "tcp/zenoh:7447", "--select", "twin/state/l2-$$*", "--name", "infer-l2",
              "--model", "default"]
    depends_on:
      zenoh:
        condition: service_healthy
    healthcheck:
      <<: *fleet-infer-health
      test: ["CMD", "twin-health", "--connect", "tcp/zenoh:7447", "--node", "infer", "--bearing-id", "infer-l2"]

  viz-fleet:
    <<: *node
    profiles: ["fleet"]
    command: ["twin-viz", "--connect", "tcp/zenoh:7447", "--select", "twin/*/l$$*", "--name", "viz-fleet",
              "--record", "/recordings/fleet-{start}.rrd"]
    volumes:
      - ./recordings:/recordings
    depends_on:
      zenoh:
        condition: service_healthy
    healthcheck:
      test: ["CMD", "twin-health", "--connect", "tcp/zenoh:7447", "--node", "viz", "--bearing-id", "viz-fleet"]
      interval: 10s
      timeout: 8s
      retries: 6
      start_period: 30s

  monitor-fleet:
    <<: *node
    profiles: ["fleet"]
    command: ["twin-monitor", "--connect", "tcp/zenoh:7447", "--select", "twin/state/l$$*", "--name",
              "monitor-fleet"]
    depends_on:
      zenoh:
        condition: service_healthy
    healthcheck:
      test: ["CMD", "twin-health", "--connect", "tcp/zenoh:7447", "--node", "monitor", "--bearing-id",
             "monitor-fleet"]
      interval: 10s
      timeout: 8s
      retries: 6
      start_period: 30s

  sim-l1:
    <<: *node
    profiles: ["fleet"]
    command: ["twin-sim", "--connect", "tcp/zenoh:7447", "--bearings", "10", "--prefix", "l1-", "--load", "13000",
              "--speed-rpm", "3000", "--speed", "1"]
    depends_on: &fleet-listeners
      # stream only once every shard, the monitor and the recorder listen
      infer-l1:
        condition: service_healthy
      infer-l2:
        condition: service_healthy
      monitor-fleet:
        condition: service_healthy
      viz-fleet:
        condition: service_healthy

  sim-l2:
    <<: *node
    profiles: ["fleet"]
    command: ["twin-sim", "--connect", "tcp/zenoh:7447", "--bearings", "10", "--prefix", "l2-", "--load", "13000",
              "--speed-rpm", "3000", "--speed", "1", "--dented"]
    depends_on: *fleet-listeners
