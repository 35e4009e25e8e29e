"""edge/glove"""
