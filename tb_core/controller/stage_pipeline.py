"""The compiler pipeline of the control step's kernel (`kernel.stack_kernel`): numba's own, and one pass after the
inlining of its stages that has each stage read the kernel's arguments themselves, not a copy of them.

numba inlines a stage (`inline="always"`) by binding each of its parameters to the caller's variable with a copy
(`stage_param = caller_var`). A copy of an array is a reference of its own: counted up where the stage starts and
down after its last use, most often blocks later, past the stage's own temporaries' releases, which numba's pruning
of reference counts does not see through. With the kernel's arrays handed to every stage that was about a hundred
reference counts a step more than the kernel written whole made, a few percent of its cost. Nothing is computed
differently: a parameter bound once to an argument the kernel never rebinds is that argument.
"""

from __future__ import annotations

from numba.core import ir
from numba.core.compiler import CompilerBase, DefaultPassBuilder
from numba.core.compiler_machinery import FunctionPass, PassManager, register_pass
from numba.core.ir_utils import build_definitions, replace_vars
from numba.core.untyped_passes import InlineInlinables


@register_pass(mutates_CFG=False, analysis_only=False)
class ArgumentsForCopies(FunctionPass):
    """Every variable assigned once, from a function argument itself assigned once, replaced by that argument."""

    _name = "arguments_for_copies"

    def __init__(self) -> None:
        FunctionPass.__init__(self)

    def run_pass(self, state: object) -> bool:
        func_ir = state.func_ir  # type: ignore[attr-defined]
        definitions = build_definitions(func_ir.blocks)
        arguments = {name for name, d in definitions.items() if len(d) == 1 and isinstance(d[0], ir.Arg)}
        copies: dict[str, ir.Var] = {}
        for block in func_ir.blocks.values():
            kept = []
            for stmt in block.body:
                if (
                    isinstance(stmt, ir.Assign)
                    and isinstance(stmt.value, ir.Var)
                    and stmt.value.name in arguments
                    and len(definitions[stmt.target.name]) == 1
                ):
                    copies[stmt.target.name] = stmt.value
                else:
                    kept.append(stmt)
            block.body = kept
        if not copies:
            return False
        replace_vars(func_ir.blocks, copies)
        func_ir._definitions = build_definitions(func_ir.blocks)
        return True


class StagePipeline(CompilerBase):
    """numba's nopython pipeline with `ArgumentsForCopies` right after the inlining."""

    def define_pipelines(self) -> list[PassManager]:
        pm = DefaultPassBuilder.define_nopython_pipeline(self.state)
        pm.add_pass_after(ArgumentsForCopies, InlineInlinables)
        pm.finalize()
        return [pm]
