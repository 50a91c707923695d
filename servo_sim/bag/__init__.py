"""rosbag2 (Jazzy, metadata v9) bags in MCAP: writer, reader, reindex, message definitions.

Pure: nothing here imports rclpy.
"""

from servo_sim.bag.metadata import TopicInfo
from servo_sim.bag.msgdefs import message_definition, type_description_hash
from servo_sim.bag.qos import LOOP_QOS, QosProfile, qos_profiles_yaml
from servo_sim.bag.reader import BagMessage, BagReader
from servo_sim.bag.reindex import reindex
from servo_sim.bag.writer import BagWriter

__all__ = ['BagMessage', 'BagReader', 'BagWriter', 'LOOP_QOS', 'QosProfile', 'TopicInfo',
           'message_definition', 'qos_profiles_yaml', 'reindex', 'type_description_hash']
