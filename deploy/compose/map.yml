# Serve your own OSM extract instead of the bundled Vaduz map:
#   PGG_MAP_FILE=./my-campus.osm.pbf docker compose -f docker-compose.yml -f deploy/compose/map.yml up
# The file is mounted read-only at /maps/<name> in the gateway and grounding
# containers (both load the map). The loader picks the format by the file name,
# so set PGG_MAP_NAME (default map.osm.gz) with the file's own extension:
# .osm, .osm.gz, .osm.bz2, .osm.pbf or .geojson.
services:
  gateway:
    environment:
      PGG_MAP: /maps/${PGG_MAP_NAME:-map.osm.gz}
    volumes:
      - ${PGG_MAP_FILE:?set PGG_MAP_FILE to the OSM extract to serve}:/maps/${PGG_MAP_NAME:-map.osm.gz}:ro
  grounding:
    environment:
      PGG_MAP: /maps/${PGG_MAP_NAME:-map.osm.gz}
    volumes:
      - ${PGG_MAP_FILE:?set PGG_MAP_FILE to the OSM extract to serve}:/maps/${PGG_MAP_NAME:-map.osm.gz}:ro
