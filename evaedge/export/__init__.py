"""torch -> ONNX export of the EVA-Flow per-bin step graph (extra `export`: torch, onnx).

    from evaedge.export import export_step_graph
    report = export_step_graph("ckpt.pt", "model.onnx", dynamic=True)

The contract the graph follows is in evaedge.contract and docs/design.md ("The ONNX step contract").
"""

from evaedge.export.pipeline import ExportReport, export_model, export_step_graph

__all__ = ["ExportReport", "export_model", "export_step_graph"]
