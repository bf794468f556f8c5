"""Depth camera node: the scan document's [camera] backend (a user's cloud file, Azure Kinect,
RealSense, or sim) -> one PointCloud per CameraRequest, in the camera frame with the camera's pose in
the arm base frame (the document's `camera.to_base`) as the cloud's pose, and the same transform as a
base -> camera FrameTransform for Foxglove.

    prospect node camera --config scan.toml
"""

from __future__ import annotations

from prospect_flow import topics
from prospect_flow.nodes.devices import CameraHandler, DeviceNode, Handlers
from prospect_flow.rig.config import CameraBackend


class CameraNode(DeviceNode):
    name = "camera"
    description = "the depth camera of the document's [camera] backend: one point cloud per request"
    inputs = (topics.CAMERA_REQUEST.key,)
    outputs = (topics.CAMERA_POINTS.key, topics.TF.key, topics.NODE_ERROR.key_for("camera"))

    def bind(self) -> Handlers:
        if self.rig.camera.backend is CameraBackend.FILE:
            # a recorded cloud has no acquisition time of its own: it is "taken" when asked for, so it
            # carries the request's stamp (the node's clock), and a scan on it replays exactly
            self.clock = self.ctx.clock
        # to_base, or (a sim backend without one: CameraSection requires it off sim) where the world put it
        pose = self.rig.camera.pose()
        if pose is None:
            world = self.backend.sim
            pose = self.backend.camera_pose() if world is None else (world.camera_pose.translation,
                                                                      world.camera_pose.rotation)
        translation, rotation = pose
        camera = self.rig.camera
        colored = {CameraBackend.FILE: camera.file.color, CameraBackend.AZURE_KINECT: camera.azure_kinect.color,
                   CameraBackend.REALSENSE: camera.realsense.color}.get(camera.backend, False)
        self.handler = CameraHandler(self.backend.device, self.clock, pose=lambda: (translation, rotation),
                                     colored=colored)
        return {topics.CAMERA_REQUEST.key: self.handler.on_request}
