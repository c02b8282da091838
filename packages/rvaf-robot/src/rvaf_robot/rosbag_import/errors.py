"""What ``rvaf import rosbag`` refuses a bag with (the mapping file has ``MappingError``)."""


class BagError(ValueError):
    """A bag that cannot become an episode: the message names the topic and the problem."""
