"""Opens a package's material.usda with usd-core and prints, as JSON, what a USD consumer sees:
the mesh, the material bound to it (UsdShadeMaterialBindingAPI) and its UsdPreviewSurface
inputs (for a texture-driven input, the texture's file, colour space and scale)."""
import json
import sys

from pxr import Usd, UsdGeom, UsdShade


def value_of(inp):
    """The input's value, or what drives it when it is connected to a UsdUVTexture."""
    if inp.HasConnectedSource():
        source, _, _ = inp.GetConnectedSource()
        shader = UsdShade.Shader(source.GetPrim())
        out = {"texture_of": str(shader.GetIdAttr().Get())}
        for name in ("file", "sourceColorSpace", "scale", "bias"):
            i = shader.GetInput(name)
            v = i.Get() if i else None
            if v is not None:
                out[name] = v.path if hasattr(v, "path") else (list(v) if hasattr(v, "__len__") and not isinstance(v, str) else v)
        return out
    v = inp.Get()
    return list(v) if hasattr(v, "__len__") and not isinstance(v, str) else v


def main(path):
    stage = Usd.Stage.Open(path)
    if stage is None:
        print(json.dumps({"error": "stage did not open"}))
        return 1
    meshes = [p for p in stage.Traverse() if p.IsA(UsdGeom.Mesh)]
    report = {"up_axis": str(UsdGeom.GetStageUpAxis(stage)), "default_prim": str(stage.GetDefaultPrim().GetPath()), "meshes": []}
    for prim in meshes:
        mesh = UsdGeom.Mesh(prim)
        material, _ = UsdShade.MaterialBindingAPI(prim).ComputeBoundMaterial()
        entry = {"path": str(prim.GetPath()), "points": len(mesh.GetPointsAttr().Get() or []),
                 "faces": len(mesh.GetFaceVertexCountsAttr().Get() or []), "material": None}
        if material:
            shader = material.ComputeSurfaceSource()[0]
            entry["material"] = {"path": str(material.GetPath()),
                                 "shader_id": str(shader.GetIdAttr().Get()) if shader else None,
                                 "inputs": {i.GetBaseName(): value_of(i) for i in shader.GetInputs()} if shader else {}}
        report["meshes"].append(entry)
    print(json.dumps(report))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1]))
