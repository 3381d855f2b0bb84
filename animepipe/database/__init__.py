"""The motion database: PCA + FastICA per motion group, the Anime Graph."""
