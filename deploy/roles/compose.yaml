# The whole site on one container host, each role in its own container, mutual TLS
# between them (the router container is named glh-router.local, as in zenoh/*.json5).
#   glh deploy certs --out deploy/roles/certs --san router=glh-router.local
#   podman compose -f deploy/roles/compose.yaml up        (or docker compose)
# Mount a real checkpoint at ./models/tk-stgn.pt; the hand uses the simulated Inspire hand here.
x-glh: &glh
  image: glh
  build: {context: ../.., dockerfile: deploy/roles/Containerfile}
  restart: always
  volumes: ["./certs:/etc/glh/certs:ro"]
services:
  router:
    <<: *glh
    hostname: glh-router.local
    networks: {glh: {aliases: [glh-router.local]}}
    command: ["router", "--zenoh-config", "/etc/glh/zenoh/router.json5"]
  wearable:
    <<: *glh
    command: ["glove", "--source", "synthetic", "--rig", "lab1", "--zenoh-config", "/etc/glh/zenoh/wearable.json5"]
  inference-a: &infer
    <<: *glh
    volumes: ["./certs:/etc/glh/certs:ro", "./models:/var/lib/glh/models:ro"]
    command: ["infer", "--checkpoint", "/var/lib/glh/models/tk-stgn.pt", "--zenoh-config", "/etc/glh/zenoh/inference.json5"]
  inference-b: *infer
  hand:
    <<: *glh
    command: ["hand", "--rig", "lab1", "--profile", "inspire-right", "--driver", "inspire", "--port", "sim://inspire",
              "--zenoh-config", "/etc/glh/zenoh/hand.json5"]
  recorder:
    <<: *glh
    volumes: ["./certs:/etc/glh/certs:ro", "recordings:/var/lib/glh/recordings"]
    command: ["record", "--out", "/var/lib/glh/recordings", "--no-rrd", "--zenoh-config", "/etc/glh/zenoh/recorder.json5"]
networks: {glh: {}}
volumes: {recordings: {}}
