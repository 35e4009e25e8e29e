# The whole site on one container host, each role in its own container, mutual TLS
# between them (the router container is named glh-router.local, as in zenoh/*.json5).
#   glh deploy certs --out deploy/roles/certs --san router=glh-router.local
#   podman compose -f deploy/roles/compose.yaml up        (or docker compose)
# Mount a real checkpoint at ./models/tk-stgn.pt; the hand uses the simulated Inspire hand here.
# Each role's image is built with its own pip extra (build arg EXTRAS, see the Containerfile).
x-glh: &glh
  restart: always
  volumes: ["./certs:/etc/glh/certs:ro"]
services:
  router:
    <<: *glh
    image: glh-router
    build: {context: ../.., dockerfile: deploy/roles/Containerfile, args: {EXTRAS: deploy}}
    hostname: glh-router.local
    networks: {glh: {aliases: [glh-router.local]}}
    command: ["router", "--zenoh-config", "/etc/glh/zenoh/router.json5"]
  wearable:
    <<: *glh
    image: glh-wearable
    build: {context: ../.., dockerfile: deploy/roles/Containerfile, args: {EXTRAS: wearable}}
    command: ["glove", "--source", "synthetic", "--rig", "lab1", "--zenoh-config", "/etc/glh/zenoh/wearable.json5"]
  inference-a: &infer
    <<: *glh
    image: glh-inference
    build: {context: ../.., dockerfile: deploy/roles/Containerfile, args: {EXTRAS: inference}}
    volumes: ["./certs:/etc/glh/certs:ro", "./models:/var/lib/glh/models:ro"]
    command: ["infer", "--checkpoint", "/var/lib/glh/models/tk-stgn.pt", "--zenoh-config", "/etc/glh/zenoh/inference.json5"]
  inference-b: *infer
  hand:
    <<: *glh
    image: glh-hand
    build: {context: ../.., dockerfile: deploy/roles/Containerfile, args: {EXTRAS: hand}}
    command: ["hand", "--rig", "lab1", "--profile", "inspire-right", "--driver", "inspire", "--port", "sim://inspire", "--simulated",
              "--zenoh-config", "/etc/glh/zenoh/hand.json5"]
  recorder:
    <<: *glh
    image: glh-recorder
    build: {context: ../.., dockerfile: deploy/roles/Containerfile, args: {EXTRAS: recorder}}
    volumes: ["./certs:/etc/glh/certs:ro", "recordings:/var/lib/glh/recordings"]
    command: ["record", "--out", "/var/lib/glh/recordings", "--no-rrd", "--zenoh-config", "/etc/glh/zenoh/recorder.json5"]
networks: {glh: {}}
volumes: {recordings: {}}
