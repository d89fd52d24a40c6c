"""The live 3-D view of the patch in a browser (`shapesense view`): a web server that is a client of the daemon."""
