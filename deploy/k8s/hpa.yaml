# Scale on CPU: a replica's denoising keeps its intra-op threads busy, so CPU utilisation
# tracks load well; 70% leaves headroom for a burst while new pods load their model.
apiVersion: autoscaling/v2
kind: HorizontalPodAutoscaler
metadata:
  name: walkgen
  labels:
    app.kubernetes.io/name: walkgen
spec:
  scaleTargetRef:
    apiVersion: apps/v1
    kind: Deployment
    name: walkgen
  minReplicas: 2
  maxReplicas: 10
  metrics:
    - type: Resource
      resource:
        name: cpu
        target:
          type: Utilization
          averageUtilization: 70
  behavior:
    scaleUp:
      stabilizationWindowSeconds: 0
      policies:
        - {type: Pods, value: 2, periodSeconds: 30}
    scaleDown:
      # Slow to scale in: every removed pod drains its streams first.
      stabilizationWindowSeconds: 300
      policies:
        - {type: Pods, value: 1, periodSeconds: 60}
