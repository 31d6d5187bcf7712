"""Renders a package's material.gltf in Blender (headless, Cycles on the CPU) the way swatch
renders sphere.exr: orthographic camera looking along the camera frame's -z at a unit sphere
filling the image ([-1, 1] in x and y), lit only by the package's probe_hdr.exr as the world,
film exposure 0, linear float EXR out.

    blender -b --factory-startup --python-exit-code 1 --python blender_render.py -- \
        material.gltf probe_hdr.exr YAW_DEG SIZE SAMPLES out.exr

Frames (conventions.md): swatch's camera frame is +x right, +y up, +z towards the viewer; its
panorama centre is the viewing direction (-z), u = 0.75 the camera's right. Blender's world is
+z up and its equirectangular lookup puts the image centre at -x and u = 0.75 at +y, so the
camera sits on +x looking along -x with +z up (right = +y): camera (x, y, z) = Blender
(y, z, x). A probe yaw (the panorama longitude of the viewing direction) turns the lookup
direction about +z by -yaw. glTF's +y up becomes Blender's +z on import; the sphere is round.
"""
import math
import sys

import numpy

# Blender 3.4's glTF importer still uses numpy.bool, removed in numpy 1.24.
if not hasattr(numpy, "bool"):
    numpy.bool = bool

import bpy

gltf, probe, yaw_deg, size, samples, out = sys.argv[sys.argv.index("--") + 1:]
size, samples, yaw = int(size), int(samples), math.radians(float(yaw_deg))

bpy.ops.wm.read_factory_settings(use_empty=True)
bpy.ops.import_scene.gltf(filepath=gltf)
scene = bpy.context.scene

scene.render.engine = "CYCLES"
scene.cycles.device = "CPU"
scene.cycles.samples = samples
scene.cycles.use_adaptive_sampling = False
scene.cycles.use_denoising = False  # Debian's build has no OpenImageDenoise
scene.cycles.max_bounces = 4
scene.cycles.filter_width = 0.01  # one sample position per pixel centre, as swatch's renderer
scene.cycles.seed = 1
scene.render.resolution_x = size
scene.render.resolution_y = size
scene.render.resolution_percentage = 100
scene.render.film_transparent = False
scene.view_settings.view_transform = "Standard"
scene.view_settings.look = "None"
scene.view_settings.exposure = 0.0
scene.view_settings.gamma = 1.0
scene.render.image_settings.file_format = "OPEN_EXR"
scene.render.image_settings.color_depth = "32"
scene.render.image_settings.exr_codec = "ZIP"

world = bpy.data.worlds.new("probe")
scene.world = world
world.use_nodes = True
nodes, links = world.node_tree.nodes, world.node_tree.links
nodes.clear()
coords = nodes.new("ShaderNodeTexCoord")
mapping = nodes.new("ShaderNodeMapping")
mapping.vector_type = "VECTOR"
mapping.inputs["Rotation"].default_value = (0.0, 0.0, -yaw)
env = nodes.new("ShaderNodeTexEnvironment")
env.image = bpy.data.images.load(probe)
env.image.colorspace_settings.name = "Linear"
env.interpolation = "Closest"  # swatch's probe texels are piecewise constant
background = nodes.new("ShaderNodeBackground")
output = nodes.new("ShaderNodeOutputWorld")
links.new(coords.outputs["Generated"], mapping.inputs["Vector"])
links.new(mapping.outputs["Vector"], env.inputs["Vector"])
links.new(env.outputs["Color"], background.inputs["Color"])
links.new(background.outputs["Background"], output.inputs["Surface"])

cam_data = bpy.data.cameras.new("camera")
cam_data.type = "ORTHO"
cam_data.ortho_scale = 2.0
cam_data.clip_start = 0.1
cam_data.clip_end = 100.0
cam = bpy.data.objects.new("camera", cam_data)
scene.collection.objects.link(cam)
cam.location = (-10.0, 0.0, 0.0)
cam.rotation_euler = (math.pi / 2, 0.0, -math.pi / 2)
scene.camera = cam

scene.render.filepath = out
bpy.ops.render.render(write_still=True)
print("swatch-blender: rendered", out)
