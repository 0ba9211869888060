"""SplatTalk pipeline stages and the `splattalk` command-line app."""
