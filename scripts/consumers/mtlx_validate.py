"""Reads a package's material.mtlx with MaterialX's Python package, imports the standard data
libraries, validates the document and prints, as JSON, the validation result and the inputs of
its surface shader."""
import json
import sys

import MaterialX as mx


def main(path):
    doc = mx.createDocument()
    mx.readFromXmlFile(doc, path)
    stdlib = mx.createDocument()
    mx.loadLibraries(mx.getDefaultDataLibraryFolders(), mx.getDefaultDataSearchPath(), stdlib)
    doc.importLibrary(stdlib)
    valid, message = doc.validate()
    shaders = []
    for node in doc.getNodes():
        if node.getType() == "surfaceshader":
            shaders.append({"name": node.getName(), "category": node.getCategory(),
                            "nodedef": node.getNodeDef().getName() if node.getNodeDef() else None,
                            "inputs": {i.getName(): (i.getValueString() if i.getValueString() else {"node": i.getNodeName()}) for i in node.getInputs()}})
    materials = [m.getName() for m in doc.getMaterialNodes()]
    print(json.dumps({"version": doc.getVersionString(), "valid": valid, "message": message, "shaders": shaders, "materials": materials}))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1]))
