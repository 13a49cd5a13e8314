"""The orchestration layer (DESIGN §2): the command line, the demo and the study.

The only code that imports several stages (acquire, process, render); the stages meet here
through files (dataset folders, model files) and the core's types.
"""
