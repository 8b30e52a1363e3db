"""The example configs, shipped as package data (`pabal.bundled.find_config`)."""
