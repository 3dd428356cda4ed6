# hwr on Kubernetes: the Kustomize base.
#
# Render it with deploy/k8s/render, which adds what can't live in the base: the ConfigMap made
# from configs/*.toml, the run's choice of config, the Secrets (token, TLS) and the image.
# See deploy/k8s/README.md. Written for the Kustomize embedded in kubectl (Debian's
# kubernetes-client 1.20 has v2.0.3; newer kubectl has v5): plain resources and commonLabels.
commonLabels:
  app.kubernetes.io/part-of: hwr
resources:
  - replay-server.yaml
  - learner.yaml
  - actor.yaml
  - evaluator.yaml
