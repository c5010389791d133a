"""Device knowledge as data: loaders for the TOML files in ``firmware_profiles/``."""
