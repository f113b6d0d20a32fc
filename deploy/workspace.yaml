# The webserver and the daemon reach the definitions through the code server (docker-compose.yaml).
load_from:
  - grpc_server:
      host: code
      port: 4000
      location_name: ilsg
