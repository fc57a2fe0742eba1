"""The simulator's bags deserialize with real ROS 2 (rclpy) message classes."""

import numpy as np
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Odometry
from rclpy.serialization import deserialize_message
from rosbags.rosbag2 import Reader
from sensor_msgs.msg import CameraInfo, Image, Imu, NavSatFix
from sim_drive_helpers import IMAGE_W, K_TEST, write_test_drive
from std_msgs.msg import Float64

from rewag_ros.io.bag_writer import TOPICS

ROS_TYPES = {'/camera/image_raw': Image, '/camera/camera_info': CameraInfo, '/odom': Odometry,
             '/imu/data': Imu, '/compass/bearing_deg': Float64,
             '/ground_truth/pose': PoseStamped, '/ground_truth/fix': NavSatFix}


def test_every_topic_deserializes_with_rclpy(tmp_path):
    drive = write_test_drive(tmp_path / 'drive', length_m=40.0)
    first = {}
    with Reader(drive.path) as reader:
        for conn, _, raw in reader.messages():
            if conn.topic not in first:
                first[conn.topic] = deserialize_message(bytes(raw), ROS_TYPES[conn.topic])
    assert set(first) == set(TOPICS) == set(ROS_TYPES)
    img = first['/camera/image_raw']
    assert img.encoding == 'rgb8' and img.step == 3 * IMAGE_W
    assert len(img.data) == img.step * img.height
    assert np.allclose(np.asarray(first['/camera/camera_info'].k).reshape(3, 3), K_TEST)
    odom = first['/odom']
    assert (odom.header.frame_id, odom.child_frame_id) == ('odom', 'base_link')
    assert odom.pose.pose.orientation.w == 1.0  # odom starts at the identity
    imu = first['/imu/data']
    assert imu.angular_velocity_covariance[0] == -1.0
    assert imu.linear_acceleration_covariance[0] == -1.0
    assert 0.0 <= first['/compass/bearing_deg'].data < 360.0
    assert first['/ground_truth/pose'].header.frame_id == 'map'
    assert first['/ground_truth/fix'].status.status == NavSatFix().status.STATUS_FIX
