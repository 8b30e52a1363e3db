"""The trained merge policies, shipped as package data (`pabal.bundled.find_policy`)."""
